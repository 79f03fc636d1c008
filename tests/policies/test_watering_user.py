"""The plant-watering task's scripted user: it waters each pot in turn and rights the can between them."""

from __future__ import annotations

import numpy as np
import pytest

from policies.envs import watering as w
from policies.tasks import task_named
from policies.users import UserConfig
from policies.watering_user import WateringUser, pending_pot

WATERING = task_named("plant-watering")
SPEC = w.SPEC


def _carry(user: WateringUser, n_steps: int = 200) -> tuple[object, list[float], list[int]]:
    """The user on a straight carry past two pots, the arm driven straight at full speed (a stand-in policy)."""
    env = WATERING.vector_env("spill-stop", max_steps=None)
    start, goal = np.array([0.5, -0.3]), np.array([0.5, 0.3])
    pots = np.array([[*w.spout(np.array([0.5, -0.15])), 0.2], [*w.spout(np.array([0.5, 0.08])), 0.2]])
    env.reset(np.array([[*start, 0.0]]), goal[None], pots[None], novel=True)
    partition, tilts, over = WATERING.partition(), [], []
    user.reset()
    for _ in range(n_steps):
        if env.done[0]:
            break
        way = env.goal[0] - env.pos[0]
        policy = np.array([[*(way / max(np.linalg.norm(way), 1e-9)), -1.0]])
        env.step(partition.combine(user.act(env), policy))
        tilts.append(float(env.theta[0]))
        over.append(int(w.under_spout(env.pos, env.subgoals, env.has_subgoal)[0]))
    return env, tilts, over


def test_it_waters_each_pot_in_turn_and_rights_the_can_between_them() -> None:
    env, tilts, over = _carry(WATERING.scripted_user())
    assert env.success[0] and env.reached[0].all()  # type: ignore[attr-defined]
    tilts_, over_ = np.array(tilts), np.array(over)
    rising = np.diff(np.concatenate([[0.0], tilts_])) > 0
    assert np.count_nonzero(rising[1:] & ~rising[:-1]) + rising[0] == 2  # two pours: one per pot, in turn
    assert (rising & (over_ == 0)).any() and (rising & (over_ == 1)).any() and not (rising & (over_ == -1)).any()
    gap = np.flatnonzero(over_ == -1)
    between = gap[(gap > np.flatnonzero(over_ == 0).max()) & (gap < np.flatnonzero(over_ == 1).min())]
    assert len(between) and (np.diff(tilts_)[between - 1] < 0).all()  # righting the can between the pots
    assert tilts_[over_ == 0].max() == SPEC.max_tilt and tilts_[-1] == 0.0  # full tilt over a pot, upright at the end


def test_a_lagging_user_tilts_later() -> None:
    _, prompt, _ = _carry(WateringUser(UserConfig()))
    _, late, _ = _carry(WateringUser(UserConfig(lag_steps=4)))
    assert np.argmax(np.array(late) > 0) == np.argmax(np.array(prompt) > 0) + 4


def test_keys_tilt_at_full_rate_or_not_at_all() -> None:
    user = WateringUser(UserConfig(keys=True))
    env, _, _ = _carry(user, n_steps=5)
    command = user.act(env)
    assert set(np.unique(command[:, 2])) <= {-1.0, 0.0, 1.0} and (command[:, :2] == 0).all()


def test_the_next_pot_is_the_first_dry_one() -> None:
    reached = np.array([[True, False, False], [True, True, True], [False, True, False]])
    assert pending_pot(reached).tolist() == [1, -1, 0]
    assert pending_pot(np.zeros((2, 0), dtype=bool)).tolist() == [-1, -1]


def test_sally_pours_along_the_way_from_the_first_pot_until_every_pot_has_its_volume() -> None:
    env, tilts, over = _carry(WateringUser(UserConfig(habit="along")))
    assert env.reached[0].all()  # type: ignore[attr-defined]
    tilts_, over_ = np.array(tilts), np.array(over)
    first, second = np.flatnonzero(over_ == 0).min(), np.flatnonzero(over_ == 1)
    between = np.flatnonzero(over_ == -1)
    between = between[(between > np.flatnonzero(over_ == 0).max()) & (between < second.min())]
    assert (tilts_[:first] == 0).all() and len(between)  # upright until the first pot
    assert (tilts_[between] == SPEC.max_tilt).all()  # still pouring between the pots: she expects the arm to go on
    assert tilts_[-1] == 0.0  # righted once every pot has its volume


def test_an_unknown_habit_is_refused() -> None:
    with pytest.raises(ValueError, match="unknown habit 'sprinkle'"):
        WateringUser(UserConfig(habit="sprinkle"))
