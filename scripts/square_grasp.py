"""How far NutAssemblySquare policies get, read from ``membot trace`` CSVs against the scripted demos: whether the hand
turns the short way, reaches the expert's grasp on the handle and closes there, lifts the nut or jams it on the peg,
and where (in the nut's frame) it first closes.

Why: a Square policy can fail long before the peg. This reads off whether it grasps the handle as the demos do, so a
change to the data or the training can be judged on the step that fails, not only on the final success rate.

    python scripts/square_grasp.py --dataset=ROOT --trace clean=CLEAN.csv dart=DART.csv --output=DIR

writes ``DIR/grasp.md`` (the table), ``DIR/episodes.csv`` (one row per traced episode) and ``DIR/run.json``.
"""

from __future__ import annotations

import argparse
import glob
import json
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from membot.data.writing import write_json_atomic, write_text_atomic  # noqa: E402
from membot.experts.robosuite import quat_yaw, wrap_angle  # noqa: E402
from membot.machine import machine  # noqa: E402

# robosuite's Square state (robomimic's low-dim keys): eef pos 0-2, eef quat 3-6 (x y z w), gripper 7-8, then the
# object: nut-to-eef pos and quat (9-15), the nut's pos 16-18 and quat 19-22
EEF, EEF_QUAT, NUT, NUT_QUAT = slice(0, 3), slice(3, 7), slice(16, 19), slice(19, 23)
STATE_DIM = 23
GRIPPER = 6  # the action's gripper command: > 0 closes
LIFTED = 0.05  # m above where the nut rests: the nut is off the table
# the scripted expert descends onto the handle once turned within 50 mrad and closes within 8 mm of its grasp point
EXPERT_TURN, EXPERT_REACH = 0.05, 0.008
# the square peg's axis (robosuite places it at the same spot every episode) and the height above which a nut's
# centre sits on the peg's top instead of down the peg (the top is at about 0.93 m)
PEG_XY, ON_TOP = np.array([0.23, 0.10]), 0.93
POS = ["hand_x", "hand_y", "hand_z"]  # the hand in the nut's frame at the first close
SETTLED = 10  # steps: the nut is placed above the table at reset and has dropped onto it by then
WIDE_TURN = 1.0  # rad the hand has to turn at the start: a wide turn
LONG_WAY = 0.1  # rad farther from the grasp turn after SETTLED steps than at the start: turning the long way round


def hand_in_nut_frame(state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per step: the hand's position in the nut's frame (m; x along the handle from the nut's centre) and its turn
    from the demos' grasp (rad; the handle is symmetric, so modulo pi)."""
    nut_yaw, hand_yaw = quat_yaw(state[:, NUT_QUAT]), quat_yaw(state[:, EEF_QUAT])
    d = state[:, EEF] - state[:, NUT]
    c, s = np.cos(-nut_yaw), np.sin(-nut_yaw)
    local = np.stack([c * d[:, 0] - s * d[:, 1], s * d[:, 0] + c * d[:, 1], d[:, 2]], axis=1)
    # the eef quaternion's x axis sits a quarter turn from the handle when the hand grasps it as the expert does
    return local, wrap_angle(hand_yaw - nut_yaw - np.pi / 2, np.pi)


def first_close(state: np.ndarray, action: np.ndarray) -> dict[str, float] | None:
    """The hand in the nut's frame and its turn at the first step whose gripper command closes; None when it never
    closes."""
    closes = np.flatnonzero(action[:, GRIPPER] > 0)
    if not len(closes):
        return None
    t = int(closes[0])
    local, turn = hand_in_nut_frame(state[t:t + 1])
    return {"close_step": t, "hand_x": local[0, 0], "hand_y": local[0, 1], "hand_z": local[0, 2],
            "turn": float(turn[0])}


def as_expert(closes: pd.DataFrame, centre: np.ndarray) -> np.ndarray:
    """Whether each first close is one the expert would make: within its reach of ``centre`` (the demos' mean grasp
    point) and its turn tolerance; False for an episode that never closed."""
    off = np.linalg.norm(closes[POS].to_numpy(float) - centre, axis=1)
    return (off < EXPERT_REACH) & (closes["turn"].abs().to_numpy(float) < EXPERT_TURN)


def turned_long_way(turn: np.ndarray) -> bool:
    """Whether the hand turned away from its grasp over the first steps (the parallel gripper grasps the handle from
    either side, so the expert takes the shorter of the two turns): farther from it at SETTLED than at the start."""
    return abs(turn[min(SETTLED, len(turn) - 1)]) > abs(turn[0]) + LONG_WAY


def load_demos(root: Path) -> list[tuple[np.ndarray, np.ndarray]]:
    meta = json.loads((root / "meta" / "robomimic.json").read_text())
    if meta["env_args"]["env_name"] != "NutAssemblySquare":
        raise ValueError(f"{root}: a {meta['env_args']['env_name']} dataset, not NutAssemblySquare")
    files = sorted(glob.glob(str(root / "data" / "*" / "*.parquet")))
    table = pd.concat(pd.read_parquet(f, columns=["observation.state", "action", "episode_index"]) for f in files)
    return [(np.stack(e["observation.state"].to_numpy()), np.stack(e["action"].to_numpy()))
            for _, e in table.groupby("episode_index")]


def trace_episodes(path: Path, centre: np.ndarray) -> list[dict]:
    """One row per traced episode: its outcome, whether the hand ever stood where the expert closes (``centre``, the
    demos' mean grasp point, within the expert's tolerances) and closed there, and its first close."""
    t = pd.read_csv(path)
    states = [f"state_{j}" for j in range(STATE_DIM)]
    missing = [c for c in (*states, f"action_{GRIPPER}", "success", "episode") if c not in t.columns]
    if missing or f"state_{STATE_DIM}" in t.columns:
        raise ValueError(f"{path}: not a NutAssemblySquare trace (columns missing: {missing[:3]}, or a wider state)")
    out = []
    for (method, mode, p, seed, ep), e in t.groupby(["method", "mode", "p", "seed", "episode"], sort=True):
        state, action = e[states].to_numpy(), e[[f"action_{j}" for j in range(7)]].to_numpy()
        nut_z = state[SETTLED:, NUT][:, 2]
        grasp = first_close(state, action) or {}
        local, turn = hand_in_nut_frame(state)
        off = np.linalg.norm(local - centre, axis=1)
        reached = (off < EXPERT_REACH) & (np.abs(turn) < EXPERT_TURN)
        out.append({"method": method, "mode": mode, "p": p, "seed": seed, "episode": ep, "steps": len(e),
                    "success": bool(e["success"].max()), "start_turn": float(turn[0]),
                    "long_way": bool(turned_long_way(turn)),
                    "nearest_mm": float(off.min() * 1000), "turn_at_nearest": float(turn[off.argmin()]),
                    "reached": bool(reached.any()), "closed_there": bool((reached & (action[:, GRIPPER] > 0)).any()),
                    "lifted": bool((nut_z > nut_z[0] + LIFTED).any()),
                    "ended_on_peg_top": bool(np.linalg.norm(state[-1, NUT][:2] - PEG_XY) < 0.02
                                             and state[-1, NUT][2] > ON_TOP and not e["success"].max()),
                    "closes": int(((action[1:, GRIPPER] > 0) & (action[:-1, GRIPPER] <= 0)).sum()
                                  + (action[0, GRIPPER] > 0)), **grasp})
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--dataset", required=True, help="the LeRobot dataset the policies were trained on")
    ap.add_argument("--trace", nargs="+", required=True, help="NAME=CSV, a membot trace of Square episodes")
    ap.add_argument("--output", required=True)
    ap.add_argument("--started", type=float, help="unix time the target began (its cells and traces included)")
    args = ap.parse_args()
    start = time.perf_counter()
    episodes = load_demos(Path(args.dataset))
    demos = [g for g in (first_close(s, a) for s, a in episodes) if g]
    demo = pd.DataFrame(demos)
    turns = [hand_in_nut_frame(state)[1] for state, _ in episodes]  # each demo's turn from its grasp, per step
    demo_wide = sum(abs(turn[0]) > WIDE_TURN for turn in turns)
    demo_long = sum(turned_long_way(turn) for turn in turns)
    centre = demo[POS].mean().to_numpy()
    demo_as_expert = int(as_expert(demo, centre).sum())
    rows = []
    for spec in args.trace:
        name, _, path = spec.partition("=")
        if not path:
            raise ValueError(f"--trace {spec!r}: expected NAME=CSV")
        rows += [{"policy": name, **r} for r in trace_episodes(Path(path), centre)]
    eps = pd.DataFrame(rows)
    cols = [*POS, "turn"]
    eps["grasp_as_expert"] = as_expert(eps, centre)

    def fmt(x: pd.Series) -> str:
        return f"{x.mean() * 1000:+.0f} ± {x.std() * 1000:.0f}"

    lines = ["# Square: does the policy reach the handle, close there, lift the nut?", "",
             f"Demos: {len(demo)} of `{args.dataset}`. Policies: the traced episodes, acting as their checkpoints "
             "select. \"Reached\": the hand stood within 8 mm of the demos' mean grasp point and 50 mrad of their "
             "turn at some step, the scripted expert's own tolerances for closing; \"closed there\": its gripper "
             "command closed at such a step. The first close: hand position in the nut's frame (mm; x along the "
             "handle from the nut's centre) and turn from the demos' grasp (mrad), mean ± std over the episodes "
             "that closed. \"Wide turn\": the hand starts more than 1 rad from its grasp turn (successes among "
             "them). \"Long way\": farther from its grasp turn after 10 steps than at the start, so turning the long "
             "way round (the parallel gripper takes the handle from either side; the expert turns the shorter way). "
             "\"Jammed\": a failure that ended with the nut within 2 cm of the peg's axis and above its top.",
             "",
             "| who | episodes | wide turn | long way | success | reached | closed there | nut lifted | "
             "jammed | first close as the expert would | closes per episode | x (mm) | y (mm) | z (mm) | turn (mrad) |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
             f"| demos | {len(episodes)} | {demo_wide} | {demo_long} | - | - | - | - | - | {demo_as_expert} | - | "
             + " | ".join(fmt(demo[c]) for c in cols) + " |"]
    for name, g in eps.groupby("policy", sort=False):
        closed = g.dropna(subset=["hand_x"])
        counts = " | ".join(str(int(g[c].sum())) for c in ("success", "reached", "closed_there", "lifted",
                                                            "ended_on_peg_top", "grasp_as_expert"))
        wide = g[g["start_turn"].abs() > WIDE_TURN]
        lines.append(f"| {name} | {len(g)} | {len(wide)} ({int(wide['success'].sum())}) | {int(g['long_way'].sum())} | "
                     f"{counts} | "
                     f"{g['closes'].mean():.1f} | " + " | ".join(fmt(closed[c]) for c in cols) + " |")
    out = Path(args.output)
    write_text_atomic(out / "grasp.md", "\n".join(lines) + "\n")
    write_text_atomic(out / "episodes.csv", eps.to_csv(index=False, float_format="%.5f"))
    write_json_atomic(out / "run.json", {"command": "python scripts/square_grasp.py " + " ".join(sys.argv[1:]),
                                         "demos": len(demo), "episodes": len(eps), "machine": machine(),
                                         "wall_s": round(time.time() - args.started if args.started
                                                                else time.perf_counter() - start, 1)})
    print("\n".join(lines))


if __name__ == "__main__":
    main()
