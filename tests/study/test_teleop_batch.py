"""Ticking many teleop trials at once (the served clock) gives what ticking each alone gives."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from policies.bundle import load_bundle
from policies.controllers import CONDITIONS, make_controller
from policies.envs import GoalNav2DVec
from policies.partition import Partition
from policies.projection import Projector
from study.teleop import TeleopTrial, tick_all


@pytest.fixture(scope="module")
def bundle():  # type: ignore[no-untyped-def]
    return load_bundle("return-first")


def _trials(bundle) -> list[TeleopTrial]:  # type: ignore[no-untyped-def]
    """Participants with their own D, every condition, zero to two subgoals, starts in and out of the workspace."""
    out = []
    for i in range(9):
        seen = Projector(bundle.history.states[i * 500 : i * 500 + 4000], bundle.projection)
        controller = make_controller(CONDITIONS[i % 3], bundle.actor, bundle.svdd, seen)
        out.append(
            TeleopTrial(
                trial_id=i,
                condition=CONDITIONS[i % 3],
                controller=controller,
                partition=Partition(("x",)),
                variant="return-first",
                start=(-1.6 + 0.4 * i, -0.7),
                goal=(0.6, 0.8),
                subgoals=[(0.2 * i - 0.8, 0.0), (0.0, 0.4)][: i % 3],
                control_hz=20,
                time_limit_s=4,
            )
        )
    return out


def test_a_round_of_all_trials_equals_one_tick_each(bundle) -> None:  # type: ignore[no-untyped-def]
    together, alone = _trials(bundle), _trials(bundle)
    rng = np.random.default_rng(0)
    rounds = 0
    while any(not t.done for t in together):
        live = [i for i, t in enumerate(together) if not t.done]
        commands = [(float(rng.uniform(-1, 1)), 0.0) for _ in live]
        batched = tick_all([together[i] for i in live], commands)
        for i, command, (record, view) in zip(live, commands, batched, strict=True):
            ref_record, ref_view = alone[i].tick(command)
            a, b = dataclasses.asdict(record), dataclasses.asdict(ref_record)
            for key in a.keys() - {"at"}:  # the wall-clock time of the step differs, of course
                if isinstance(a[key], list):  # the policy ran on a batch: equal up to BLAS rounding
                    np.testing.assert_allclose(a[key], b[key], rtol=0, atol=1e-9, err_msg=key)
                else:
                    assert a[key] == pytest.approx(b[key], abs=1e-9), key
            assert view.position == pytest.approx(ref_view.position, abs=1e-9)
            assert view.state == pytest.approx(ref_view.state, abs=1e-9)
            assert dataclasses.replace(view, position=ref_view.position, state=ref_view.state) == ref_view
        rounds += 1
    assert [t.outcome for t in together] == [t.outcome for t in alone]
    assert rounds > 10


def test_the_fixture_exercises_every_branch(bundle) -> None:  # type: ignore[no-untyped-def]
    """Out-of-distribution starts, imagined states in two conditions, and trials with and without subgoals."""
    trials = _trials(bundle)
    records = [record for record, _ in tick_all(trials, [(0.0, 0.0)] * len(trials))]
    assert any(r.ood for r in records) and not all(r.ood for r in records)
    assert {r.condition for r in records if r.imagined_state is not None} == {"ioda", "always-project"}
    assert {len(t.env.subgoals[0]) for t in trials} == {0, 1, 2}


def test_a_finished_trial_is_refused_and_envs_of_different_variants_do_not_join(bundle) -> None:  # type: ignore[no-untyped-def]
    trial = _trials(bundle)[0]
    while not trial.done:
        trial.tick((0.0, 0.0))
    with pytest.raises(RuntimeError, match="finished"):
        tick_all([trial], [(0.0, 0.0)])
    a, b = GoalNav2DVec("return-first"), GoalNav2DVec("exit-penalty")
    for env in (a, b):
        env.reset(np.zeros((1, 2)), np.ones((1, 2)))
    with pytest.raises(ValueError, match="variant"):
        GoalNav2DVec.join([a, b])
