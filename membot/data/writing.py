"""Writing LeRobot datasets safely: staged roots that appear only when complete, and a fast path."""

from __future__ import annotations

import contextlib
import json
import logging
import os
import shutil
import signal
import socket
import tempfile
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)
MEMBOT_META = "meta/membot.json"


def default_root(repo_id: str) -> Path:
    """Where a dataset lives when no ``--root`` is given: LeRobot's own cache, ``$HF_LEROBOT_HOME/<repo_id>``.

    ``LeRobotDataset(repo_id)`` looks there first, so a dataset collected without ``--root`` loads by
    repo id alone, with no Hub involved.
    """
    from lerobot.utils.constants import HF_LEROBOT_HOME  # LeRobot's package imports torch: only when asked

    return Path(HF_LEROBOT_HOME) / repo_id


def holds_dataset(root: str | Path) -> bool:
    """Whether a LeRobot dataset is at ``root`` (its meta/info.json)."""
    return (Path(root) / "meta" / "info.json").is_file()


def require_dataset(root: str | Path) -> Path:
    """``root``, checked to hold a LeRobot dataset: for a folder that does not, LeRobot goes to the Hub and,
    offline, fails with a connection traceback."""
    root = Path(root)
    if not holds_dataset(root):
        raise FileNotFoundError(f"no LeRobot dataset at {root.resolve()} (no meta/info.json): name its folder "
                                "with --root, or a dataset under $HF_LEROBOT_HOME with --repo_id")
    return root


def staging_dir(target: Path) -> Path:
    """A fresh folder beside ``target`` to build it in, named ``.<name>.tmp-<host>-<pid>-*`` so that a later run
    can tell a dead run's leftovers (``remove_stale_staging``) from a live run's work."""
    remove_stale_staging(target)
    return Path(tempfile.mkdtemp(prefix=f".{target.name}.tmp-{socket.gethostname()}-{os.getpid()}-", dir=target.parent))


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's live process
        return True
    return True


def remove_stale_staging(target: Path) -> list[Path]:
    """Delete the staging folders beside ``target`` whose run died (``kill -9``, a crash) on this host; log the
    ones it cannot judge (another host, or a name without a pid). Returns the folders removed."""
    removed = []
    host = socket.gethostname()
    for folder in sorted(Path(target).parent.glob(f".{Path(target).name}.tmp-*")):
        owner = folder.name[len(f".{Path(target).name}.tmp-"):].rsplit("-", 2)
        if len(owner) == 3 and owner[0] == host and owner[1].isdigit():
            if not _alive(int(owner[1])):
                shutil.rmtree(folder, ignore_errors=True)
                log.info("removed %s, the staging folder of a run that died (pid %s)", folder, owner[1])
                removed.append(folder)
        elif len(owner) != 3 or owner[0] != host:
            log.warning("%s looks like the staging folder of an interrupted run (no live owner known); "
                        "delete it if no other run is writing %s", folder, target)
    return removed


@contextlib.contextmanager
def staged_root(root: Path, overwrite: bool = False) -> Iterator[Path]:
    """Yield a fresh path beside ``root`` to build a dataset in; move it to ``root`` only on success.

    An exception or Ctrl-C inside the block deletes the staging folder, so ``root`` never holds a
    half-written dataset. With ``overwrite`` an existing ``root`` is replaced only once the new one is
    complete.
    """
    root = Path(root).expanduser().resolve()
    if root.exists() and not overwrite:
        raise FileExistsError(f"dataset root {root} already exists; pass --overwrite=true to replace it")
    root.parent.mkdir(parents=True, exist_ok=True)
    staging = staging_dir(root)
    try:
        built = staging / root.name
        yield built
        if not built.is_dir():
            raise RuntimeError(f"nothing was written to the staging root {built}")
        if root.exists():
            old = staging / f"{root.name}.old"
            os.replace(root, old)
        os.replace(built, root)
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def _has_image_features(features: dict[str, dict]) -> bool:
    return any(ft["dtype"] in ("image", "video") for ft in features.values())


@contextlib.contextmanager
def episode_writes(features: dict[str, dict]) -> Iterator[None]:
    """How LeRobot's writer saves this package's episodes: a dataset without image features skips LeRobot's per-row
    image-embedding pass, and one with them keeps the pass without the progress bar it prints for every episode.

    lerobot 0.6.1 runs ``embed_images`` (a row-by-row ``datasets.map``) on every saved episode. With no images it
    changes nothing but costs about 1 ms per frame, more than the simulator itself (``make bench-collect`` measures
    it), so only the name inside LeRobot's writer module is swapped, only for the block. With images the pass is
    needed, but its "Map:" bar, one per episode, buries the collector's own bar: Hugging Face ``datasets``' bars are
    off for the block and back as they were after it.
    """
    if _has_image_features(features):
        import datasets

        shown = datasets.is_progress_bar_enabled()
        datasets.disable_progress_bars()
        try:
            yield
        finally:
            if shown:
                datasets.enable_progress_bars()
        return
    import lerobot.datasets.dataset_writer as _lerobot_writer

    original = _lerobot_writer.embed_images
    _lerobot_writer.embed_images = lambda dataset: dataset
    try:
        yield
    finally:
        _lerobot_writer.embed_images = original


@contextlib.contextmanager
def interrupt_between_episodes() -> Iterator[threading.Event]:
    """Ctrl-C sets a flag that the writer honours after the episode in hand.

    Third-party code on the write path can catch and drop a KeyboardInterrupt raised inside it (``datasets``
    catches it around some Arrow writes), which made Ctrl-C under load silently ignored. Off the main thread
    signals cannot be caught, and the flag simply never fires.
    """
    flag = threading.Event()
    if threading.current_thread() is not threading.main_thread():
        yield flag
        return
    previous = signal.signal(signal.SIGINT, lambda signum, frame: flag.set())
    try:
        yield flag
    finally:
        signal.signal(signal.SIGINT, previous)


@contextlib.contextmanager
def atomic_path(path: Path) -> Iterator[Path]:
    """A temporary path beside ``path`` to write to; it replaces ``path`` only when the block finishes, so a
    crash or Ctrl-C leaves the old file (or none), never half of a new one."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".partial")
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def savefig_atomic(fig: Any, path: Path, **savefig_kwargs: Any) -> None:
    """``fig.savefig`` through :func:`atomic_path`; the format comes from ``path``'s suffix, which the temporary
    name lacks."""
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format=Path(path).suffix.lstrip(".") or "png", **savefig_kwargs)


def write_text_atomic(path: Path, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def write_json_atomic(path: Path, payload: Any) -> None:
    write_text_atomic(path, json.dumps(payload, indent=2, sort_keys=False) + "\n")


def read_membot_meta(root: Path) -> dict:
    path = Path(root) / MEMBOT_META
    if not path.is_file():
        raise FileNotFoundError(f"{path} not found: {root} was not written by a membot command")
    return json.loads(path.read_text())
