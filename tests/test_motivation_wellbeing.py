"""Eqs 12-14: motivations, the dominant motivation (with ties) and wellbeing/reward."""

from maggie_hw.decision.motivation import MotivationModel, dominant_of
from maggie_hw.decision.wellbeing import Wellbeing

# lab drive order: boredom, calm, energy; motivation order: relax, fun, survival
# inner states: 0 none, 1 relax, 2 fun, 3 survival


def states(lab, player="far", music="not_listening", dock="unplugged"):
    return (lab.state_index("player", player), lab.state_index("music", music),
            lab.state_index("dock", dock))


def test_eq12_activation_and_stimuli(lab):
    m = MotivationModel(lab)
    # boredom 12 >= 10 -> fun = 12 + 2 (listening); calm 9.9 < 10 -> relax 0;
    # energy 10 >= 10 -> survival = 10 + 2 (plugged)
    got = m.motivations((12.0, 9.9, 10.0), states(lab, music="listening", dock="plugged"))
    assert got == [0.0, 14.0, 12.0]
    assert m.dominant((12.0, 9.9, 10.0), states(lab, music="listening", dock="plugged")) == 2


def test_eq12_stimulus_alone_does_not_activate(lab):
    m = MotivationModel(lab)
    # boredom 9 is below L_d: the music stimulus does not make fun compete
    assert m.motivations((9.0, 0.0, 0.0), states(lab, music="listening")) == [0.0, 0.0, 0.0]
    assert m.dominant((9.0, 0.0, 0.0), states(lab, music="listening")) == 0


def test_dominant_ties_follow_scenario_order(lab):
    m = MotivationModel(lab)
    # relax = calm 12; fun = boredom 10 + 2 (listening) = 12: relax comes first in the order
    assert m.motivations((10.0, 12.0, 0.0), states(lab, music="listening")) == [12.0, 12.0, 0.0]
    assert m.dominant((10.0, 12.0, 0.0), states(lab, music="listening")) == 1
    # fun 12 vs survival 10 + 2 (plugged) = 12: fun before survival
    assert m.dominant((12.0, 0.0, 10.0), states(lab, dock="plugged")) == 2
    assert dominant_of([0.0, 0.0, 0.0]) == 0
    assert dominant_of([0.0, 3.0, 3.0]) == 2


def test_eq13_wellbeing_and_eq14_reward(lab):
    wb = Wellbeing.of(lab)
    # 20 - (0.4*10 + 0.3*20 + 0.3*5) = 20 - 11.5
    assert wb.value((10.0, 20.0, 5.0)) == 8.5
    # after: 20 - (0 + 6 + 1.8) = 12.2; reward = 12.2 - 8.5
    assert abs(wb.reward((10.0, 20.0, 5.0), (0.0, 20.0, 6.0)) - 3.7) < 1e-12
    assert wb.value((0.0, 20.0, 6.0)) >= wb.secure > wb.value((10.0, 20.0, 5.0))
    # every drive saturated: 20 - (12 + 7.5 + 12)
    assert abs(wb.value((30.0, 25.0, 40.0)) + 11.5) < 1e-12
