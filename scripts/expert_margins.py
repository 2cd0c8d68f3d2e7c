"""How far inside reach's success radius the scripted experts finish, aimed at the hand (MetaWorld's policies as
shipped) or at the TCP that success measures (make results-expert-margins).

    python scripts/expert_margins.py [--episodes 50]

Each episode runs on the demos' positions (MT1 seed 0, the standard protocol's 150 steps, no stop on success). The
margin is the success radius (5 cm) minus the TCP's distance to the goal at the last step, by which time the expert
has converged: it is how far off a policy that imitates it may end and still succeed. Writes
results/expert_margins.{json,md}.
"""

from __future__ import annotations

import argparse

import numpy as np

from membot.experts.metaworld import EXPERT_AIMS, TCP_GOAL_TASKS, success_margins
from membot.protocols import get_protocol
from membot.results import machine, write_result


def margins(task: str, aim: str, episodes: int) -> dict:
    protocol = get_protocol("standard")
    rows = success_margins(task, aim, episodes, protocol.demo_max_steps, protocol.demo_position_seed)
    reached = [first for first, _ in rows if first is not None]
    final = [margin for _, margin in rows]
    return {"task": task, "aim": aim, "episodes": episodes, "success": len(reached) / episodes,
            "steps_to_success_mean": float(np.mean(reached)) if reached else None,
            "steps_to_success_max": max(reached) if reached else None,
            "final_margin_mm_min": 1000 * min(final), "final_margin_mm_mean": 1000 * float(np.mean(final))}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=50)
    args = parser.parse_args()
    rows = [margins(task, aim, args.episodes) for task in TCP_GOAL_TASKS for aim in EXPERT_AIMS]
    table = "\n".join(
        f"| {r['task']} | {r['aim']} | {100 * r['success']:.0f} | {r['steps_to_success_mean']:.1f} / "
        f"{r['steps_to_success_max']} | {r['final_margin_mm_min']:.1f} | {r['final_margin_mm_mean']:.1f} |"
        for r in rows)
    command = f"python scripts/expert_margins.py --episodes {args.episodes}"
    m = machine()
    markdown = (
        "# Reach experts: how far inside the success radius they finish (`make results-expert-margins`)\n\n"
        f"Command: `{command}`. {args.episodes} episodes per row on the demos' positions (MT1 seed 0), 150 steps, "
        "every frame seen. Margin: 5 cm minus the TCP's distance to the goal at step 150 (mm); a policy that "
        "imitates the expert must end within it. Machine: "
        f"{m['cpu']}, {m['cores']} cores.\n\n"
        "| task | aim | success (%) | steps to success (mean / max) | final margin, min (mm) | final margin, mean "
        "(mm) |\n|---|---|---|---|---|---|\n" + table + "\n")
    write_result("expert_margins", {"command": command, "machine": m, "rows": rows}, markdown)


if __name__ == "__main__":
    main()
