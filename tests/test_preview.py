"""The valves with the whole run known ahead (exoserve.simulation.preview): the lag's matrix against
the simulation's own valves, the best held commands against commands known to make a trajectory,
and the open-loop replay against the run it replays. No timings."""

from __future__ import annotations

import numpy as np
import pytest

from exoserve.simulation.preview import Replayed, following_commands, lag_matrix
from exoserve.simulation.run import Simulator, frame_steps
from exoserve.simulation.scenario import load_scene_file, scenarios
from exoserve.simulation.valves import Valves

DT, FRAME, TAU = 0.001, 1.0 / 90.0, 0.06


def _through_valves(commands: np.ndarray, frames: np.ndarray, p0: float, valves: Valves) -> np.ndarray:
    """The pressures at each step from p0 under the commands held from each frame, by Valves.step."""
    p, out, held = np.array([p0]), [], np.cumsum(frames) - 1
    for j in range(frames.size):
        out.append(p[0])
        p = valves.step(p, np.array([commands[held[j]]]), DT)
    return np.array(out)


def test_the_lag_matrix_is_the_simulations_valves_where_rate_and_supply_do_not_bind():
    frames = frame_steps(400, DT, FRAME)
    rng = np.random.default_rng(3)
    commands = rng.uniform(100.0, 500.0, int(frames.sum()))
    wide = Valves(TAU, 1e9, -1e9, 1e9)
    lag, w = lag_matrix(frames, DT, TAU)
    assert lag.shape == (400, int(frames.sum()))
    np.testing.assert_allclose(
        lag @ commands + w * 300.0, _through_valves(commands, frames, 300.0, wide), atol=1e-9
    )


def test_commands_that_made_a_reachable_trajectory_are_found_again():
    frames = frame_steps(300, DT, FRAME)
    rng = np.random.default_rng(5)
    made = rng.uniform(50.0, 550.0, int(frames.sum()))
    target = _through_valves(made, frames, 200.0, Valves(TAU, 1e9, 0.0, 600.0))
    commands, miss = following_commands(target[:, None], frames, DT, TAU, 0.0, 600.0)
    # the last frame's command barely shows in the samples (it acts for a step or two): the rest exactly
    np.testing.assert_allclose(commands[:-1, 0], made[:-1], atol=1e-6)
    assert miss[0] < 1e-9


def test_a_fall_faster_than_the_lag_vents_is_missed_and_a_lower_floor_misses_less():
    # 100 kPa down to 0 kPa at one step: 60 ms valves cannot vent that fast from a floor of 0 kPa
    frames = frame_steps(300, DT, FRAME)
    target = np.where(np.arange(300) < 150, 100.0, 0.0)[:, None]
    commands, miss = following_commands(target, frames, DT, TAU, 0.0, 600.0)
    assert commands.min() >= 0.0 and commands.max() <= 600.0
    assert commands[:, 0].min() == 0.0  # the best vents at the floor
    assert miss[0] > 5.0  # kPa: the lag leaves the fall several kPa behind
    _, miss_low = following_commands(target, frames, DT, TAU, -600.0, 600.0)
    assert miss_low[0] < 0.5 * miss[0]


def test_with_the_rate_the_commands_stay_where_the_valves_follow_the_lag_exactly():
    # a 300 kPa step asks 60 ms valves for more than their rate (3000 kPa/s: knee 180 kPa)
    frames = frame_steps(300, DT, FRAME)
    target = np.where(np.arange(300) < 100, 100.0, 400.0)[:, None]
    free, _ = following_commands(target, frames, DT, TAU, 0.0, 600.0)
    capped, miss = following_commands(target, frames, DT, TAU, 0.0, 600.0, rate=3000.0)
    lag, w = lag_matrix(frames, DT, TAU)
    valves = Valves(TAU, 3000.0, 0.0, 600.0)
    real_free = _through_valves(free[:, 0], frames, 100.0, valves)
    real_capped = _through_valves(capped[:, 0], frames, 100.0, valves)
    assert np.abs(real_free - (lag @ free[:, 0] + w * 100.0)).max() > 10.0  # the rate bound
    np.testing.assert_allclose(real_capped, lag @ capped[:, 0] + w * 100.0, atol=1e-6)
    assert miss[0] > 0.0


def test_bad_input_is_refused_with_what_to_fix():
    frames = frame_steps(50, DT, FRAME)
    with pytest.raises(ValueError, match="finite"):
        following_commands(np.full((50, 1), np.nan), frames, DT, TAU, 0.0, 600.0)
    with pytest.raises(ValueError, match="one row per step"):
        following_commands(np.zeros((49, 1)), frames, DT, TAU, 0.0, 600.0)
    with pytest.raises(ValueError, match="positive"):
        lag_matrix(frames, DT, float("inf"))
    with pytest.raises(ValueError, match="rate"):
        following_commands(np.zeros((50, 1)), frames, DT, TAU, 0.0, 600.0, rate=float("nan"))


def test_replaying_a_runs_own_commands_gives_that_run():
    sim = Simulator()
    sc = scenarios(load_scene_file(), sim.arm, sim.config, sim.user.stiffness, [1.0])[0]
    run = sim.run(sc, "render")
    frames = frame_steps(run.t.size, sim.dt, 1.0 / sim.frame_rate)
    replay = sim.run(sc, Replayed(sim.planner, sc.band.target(), sc.start, run.p_cmd[frames]))
    np.testing.assert_array_equal(replay.p, run.p)
    np.testing.assert_allclose(replay.force, run.force, atol=1e-12)
