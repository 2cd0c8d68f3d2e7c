"""The policy plugin is a leaf: it needs lerobot and torch, not the membot library or any simulator."""

import ast
import subprocess
import sys
from pathlib import Path

PLUGIN = Path(__file__).resolve().parent.parent / "policies" / "lerobot_policy_membot"
ALLOWED = {"lerobot", "torch", "einops"} | set(sys.stdlib_module_names)
# the endpoint-aware card validation patches lerobot's Hub layer, and only there
ALLOWED_IN = {"hub_card.py": {"huggingface_hub"}}
FORBIDDEN = ("membot", "gymnasium", "metaworld", "mujoco", "robosuite")


def imported_roots(path: Path) -> set[str]:
    roots = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            roots |= {alias.name.split(".")[0] for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0:
            roots.add(node.module.split(".")[0])
    return roots


def test_plugin_source_imports_only_lerobot_torch_einops_and_the_standard_library():
    files = sorted(PLUGIN.glob("*.py"))
    assert {f.name for f in files} >= {"configuration_membot.py", "modeling_membot.py", "processor_membot.py"}
    for f in files:
        extra = imported_roots(f) - ALLOWED - ALLOWED_IN.get(f.name, set())
        assert not extra, f"{f.name} imports {sorted(extra)}"
    pyproject = (PLUGIN.parent / "pyproject.toml").read_text()
    assert "membot==" not in pyproject


def test_importing_the_plugin_loads_no_membot_module_and_no_simulator():
    # lerobot's PreTrainedPolicy imports gymnasium itself: what counts is what the plugin adds on top of lerobot
    code = ("import sys; import lerobot.policies.pretrained, lerobot.processor, lerobot.configs, lerobot.optim; "
            "before = set(sys.modules); import lerobot_policy_membot; "
            "print(sorted({m.split('.')[0] for m in set(sys.modules) - before}))")
    added = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    added = set(ast.literal_eval(added.strip().splitlines()[-1]))
    assert "lerobot_policy_membot" in added
    assert not added & set(FORBIDDEN), added
    code = "import sys, lerobot_policy_membot; print(sorted(m for m in sys.modules if m.split('.')[0] in %r))"
    loaded = subprocess.run([sys.executable, "-c", code % (("membot", "metaworld", "robosuite"),)],
                            capture_output=True, text=True, check=True).stdout.strip().splitlines()[-1]
    assert loaded == "[]"


def test_lerobot_train_runs_with_the_membot_library_unimportable(small_dataset, tmp_path):
    """`pip install -e policies/` alone is enough for `lerobot-train --policy.type=membot`."""
    cfg, root = small_dataset
    blocker = ("import sys, importlib.abc\n"
               "class Block(importlib.abc.MetaPathFinder):\n"
               "    def find_spec(self, name, path=None, target=None):\n"
               "        if name.split('.')[0] in ('membot', 'metaworld', 'robosuite'):\n"
               "            raise ImportError(f'{name} is blocked: the plugin must not need it')\n"
               "sys.meta_path.insert(0, Block())\n"
               "from lerobot.scripts.lerobot_train import main\n"
               "sys.argv = ['lerobot-train'] + sys.argv[1:]\n"
               "main()\n")
    out = tmp_path / "run"
    proc = subprocess.run(
        [sys.executable, "-c", blocker, f"--dataset.repo_id={cfg.repo_id}", f"--dataset.root={root}",
         "--dataset.video_backend=pyav", "--policy.type=membot", "--policy.device=cpu", "--policy.push_to_hub=false",
         "--policy.history=partial", "--policy.history_steps=4", "--steps=2", "--batch_size=4", "--num_workers=0",
         "--save_freq=2", "--wandb.enable=false", f"--output_dir={out}"],
        capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert (out / "checkpoints" / "last" / "pretrained_model" / "model.safetensors").is_file()
