"""scripts/square_grasp.py reads from a trace's state columns whether a Square policy reaches the handle as the expert
does, closes there, and where it first closes: the hand in the nut's frame and its turn from the expert's grasp."""

import importlib.util
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

spec = importlib.util.spec_from_file_location("square_grasp", Path(__file__).parents[1] / "scripts" / "square_grasp.py")
square_grasp = importlib.util.module_from_spec(spec)
spec.loader.exec_module(square_grasp)


def frames(nut_yaw: float, hand_yaw: float, local: tuple[float, float, float], steps: int = 30, close_at: int = 20):
    """A still scene: the nut at a yaw, a hand pointing down at an offset in the nut's frame, closing at one step."""
    c, s = np.cos(nut_yaw), np.sin(nut_yaw)
    nut = np.array([0.1, 0.2, 0.83])
    state = np.zeros((steps, 23))
    state[:, 0:3] = nut + [c * local[0] - s * local[1], s * local[0] + c * local[1], local[2]]
    state[:, 3:7] = [np.cos(hand_yaw / 2), np.sin(hand_yaw / 2), 0, 0]  # x y z w: a half turn about x, then the yaw
    state[:, 16:19] = nut
    state[:, 19:23] = [0, 0, np.sin(nut_yaw / 2), np.cos(nut_yaw / 2)]
    action = np.zeros((steps, 7))
    action[:, 6] = np.where(np.arange(steps) >= close_at, 1.0, -1.0)
    return state, action


@pytest.mark.parametrize("nut_yaw", [0.0, 0.7, -2.5])
def test_first_close_is_read_in_the_nuts_frame(nut_yaw):
    state, action = frames(nut_yaw, nut_yaw + np.pi / 2 + 0.1, (0.044, -0.003, 0.006))
    g = square_grasp.first_close(state, action)
    assert g["close_step"] == 20
    np.testing.assert_allclose([g["hand_x"], g["hand_y"], g["hand_z"], g["turn"]], [0.044, -0.003, 0.006, 0.1],
                               atol=1e-9)
    # the handle is symmetric: the hand turned a half turn more grasps it the same way
    state, action = frames(nut_yaw, nut_yaw - np.pi / 2 + 0.1, (0.044, -0.003, 0.006))
    assert square_grasp.first_close(state, action)["turn"] == pytest.approx(0.1)
    assert square_grasp.first_close(state, np.full_like(action, -1.0)) is None


def test_trace_reader_counts_closes_and_refuses_another_tasks_trace(tmp_path):
    state, action = frames(0.3, 0.3 + np.pi / 2, (0.044, 0.0, 0.006))
    action[25:, 6] = -1.0
    action[27:, 6] = 1.0  # reopened and closed again
    state[22:, 18] += 0.2  # the nut lifted with the hand
    t = pd.DataFrame({f"state_{j}": state[:, j] for j in range(23)} | {f"action_{j}": action[:, j] for j in range(7)})
    t = t.assign(method="m", mode="iid", p=1.0, seed=0, episode=0, success=False)
    t.to_csv(tmp_path / "trace.csv", index=False)
    (row,) = square_grasp.trace_episodes(tmp_path / "trace.csv", centre=np.array([0.044, 0.0, 0.006]))
    assert (row["closes"], row["lifted"], row["close_step"]) == (2, True, 20)
    assert row["reached"] and row["closed_there"] and row["nearest_mm"] == pytest.approx(0.0, abs=1e-6)
    # the same episode judged against a grasp point 1 cm along the handle: never reached, so never closed there
    (far,) = square_grasp.trace_episodes(tmp_path / "trace.csv", centre=np.array([0.054, 0.0, 0.006]))
    assert not far["reached"] and not far["closed_there"] and far["nearest_mm"] == pytest.approx(10.0)
    assert not row["ended_on_peg_top"]
    t.loc[t.index[-1], ["state_16", "state_17", "state_18"]] = [0.235, 0.10, 0.955]  # left resting on the peg's top
    t.to_csv(tmp_path / "jammed.csv", index=False)
    (jammed,) = square_grasp.trace_episodes(tmp_path / "jammed.csv", centre=np.array([0.044, 0.0, 0.006]))
    assert jammed["ended_on_peg_top"]
    t.assign(state_23=0.0).to_csv(tmp_path / "wide.csv", index=False)
    with pytest.raises(ValueError, match="wide.csv: not a NutAssemblySquare trace"):
        square_grasp.trace_episodes(tmp_path / "wide.csv", centre=np.zeros(3))


def test_a_close_counts_as_the_experts_within_its_reach_and_turn():
    centre = np.array([0.044, 0.0, 0.006])
    closes = pd.DataFrame({"hand_x": [0.044, 0.044, 0.054, np.nan], "hand_y": [0.005, 0.0, 0.0, np.nan],
                           "hand_z": [0.006, 0.006, 0.006, np.nan], "turn": [0.04, -0.06, 0.0, np.nan]})
    assert square_grasp.as_expert(closes, centre).tolist() == [True, False, False, False]
