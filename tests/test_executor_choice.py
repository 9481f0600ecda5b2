"""simulation.ExecutorChoice, driven by made-up step times: the faster executor runs, the other is probed,
and probing costs the same small share of the time whether a step takes microseconds or a third of a second."""

from __future__ import annotations

import pytest

from sootdem_cli.engine.simulation import ExecutorChoice


def drive(choice, step_s, seconds, remaining=10**12):
    """Run pieces for ``seconds`` of made-up time, a step taking step_s[team]; the time each executor ran."""
    spent = {True: 0.0, False: 0.0}
    clock = 0.0
    while clock < seconds:
        team, steps = choice.next_piece(remaining)
        t = steps * step_s(team, clock)
        choice.measured(team, steps, t)
        spent[team] += t
        clock += t
    return spent


@pytest.mark.parametrize("team_step, alone_step", [(1e-5, 1.6e-5), (0.2, 0.33), (1.6e-5, 1e-5), (0.33, 0.2)])
def test_probes_cost_a_bounded_share_of_the_time(team_step, alone_step):
    choice = ExecutorChoice()
    spent = drive(choice, lambda team, _: team_step if team else alone_step, 600.0)
    faster = team_step < alone_step
    budget = ExecutorChoice.PROBE_S / (ExecutorChoice.PROBE_EVERY * ExecutorChoice.PIECE_S)
    share = spent[not faster] / (spent[True] + spent[False])
    # The first pieces measure both executors (one piece each); after them the slower one gets probes only.
    assert 0.5 * budget < share < 1.3 * budget + (alone_step + team_step) / 600.0
    assert choice.steps[faster] > choice.steps[not faster] > 0


def test_a_change_of_speed_is_noticed_within_seconds():
    """The team is faster until t = 100 s (a core freed), then 3x slower (another process took a core): the
    one-thread executor takes over after a probe, a few seconds later."""
    choice = ExecutorChoice()
    switched_at = []

    def step_s(team, clock):
        if clock >= 100.0 and not team and not switched_at:
            switched_at.append(clock)
        return (2e-5 if clock < 100.0 else 6e-5) if team else 3e-5

    spent = drive(choice, step_s, 130.0)
    assert switched_at and switched_at[0] - 100.0 < 4 * ExecutorChoice.PROBE_EVERY * ExecutorChoice.PIECE_S
    assert spent[False] > 25.0


@pytest.mark.parametrize("step, first_pieces", [(1e-5, [1, 1, 8, 64, 200]), (0.3, [1, 1])])
def test_first_pieces_grow_until_one_is_long_enough_to_time(step, first_pieces):
    """The first piece of each executor is one untimed step (it pays the one-time costs), then the pieces grow."""
    choice = ExecutorChoice()
    pieces = []
    while choice.rate[True] is None:
        team, steps = choice.next_piece(10**9)
        assert team
        pieces.append(steps)
        choice.measured(team, steps, steps * step)
    assert pieces == first_pieces
    for warm_up in (True, False):
        team, steps = choice.next_piece(10**9)
        assert not team and steps == (1 if warm_up else pytest.approx(max(1.0, ExecutorChoice.PROBE_S / step), abs=1))
        choice.measured(team, steps, steps * step)


@pytest.mark.parametrize("slow_piece", [1, 2])
def test_a_slow_first_piece_does_not_decide(slow_piece):
    """The team's first piece (threads started, code loaded) or its first timed one (a hiccup) takes 0.1 s,
    then a step takes 1e-5 s against 1.6e-5 s alone: the team runs almost all of the first two seconds (the
    first piece, timed, had kept it idle for 7 s)."""
    choice = ExecutorChoice()
    calls = {True: 0, False: 0}

    def step_s(team, _):
        calls[team] += 1
        return 0.1 if team and calls[team] == slow_piece else (1e-5 if team else 1.6e-5)

    spent = drive(choice, step_s, 2.0)
    assert spent[True] - 0.1 > 0.9 * (spent[True] + spent[False] - 0.2)


def test_one_slow_piece_does_not_hand_the_run_to_the_slower_executor():
    """One piece of the faster executor hit by a hiccup of the machine (4x slower) leaves it the faster one;
    two in a row hand the run over."""
    choice = ExecutorChoice()
    normal = {True: 1e-5, False: 1.6e-5}
    drive(choice, lambda team, _: normal[team], 10.0)
    for slow_pieces, team_stays in ((1, True), (2, False)):
        hit = 0
        while hit < slow_pieces:
            team, steps = choice.next_piece(10**12)
            slow = team and choice.rate[True] >= choice.rate[False]  # a piece, not a probe, of the team
            choice.measured(team, steps, steps * normal[team] * (4.0 if slow else 1.0))
            hit += slow
        assert (choice.rate[True] > choice.rate[False]) is team_stays
        drive(choice, lambda team, _: normal[team], 10.0)
