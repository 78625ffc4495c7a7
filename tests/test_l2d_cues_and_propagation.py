"""Task cues, style signatures and propagation over style neighbours: the two departures acting on demo scores.

What a user relies on: a demo that backs off, regrasps, lifts and lowers or stops scores lower on its cue; the
labels decide how much a cue counts and can switch it off; one person's demos end up together, a labelled
person's unlabelled demos take on that person's label, and a saved model scores the same after loading.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from worker.l2d.config import L2DConfig
from worker.l2d.cues import (
    CUES,
    FIRST_CUES,
    WEIGHT_PENALTY,
    CueWeights,
    _fit_weights,
    held_out_accuracy,
    object_position,
    position_key,
    task_cues,
)
from worker.l2d.data import Demo
from worker.l2d.evidence import (
    FAMILIAR_NOVELTY,
    NEW_NOVELTY,
    VALIDATED_VIEWS,
    DemoCues,
    LabelledEvidence,
    chosen_view,
    combine,
    combine_cues,
    critic_weight,
    events_as_measured,
    fit_evidence,
    novelty,
)
from worker.l2d.pipeline import L2D
from worker.l2d.propagation import neighbour_graph, propagate, signatures_of, standardised
from worker.l2d.style import LEGACY_DROPPED, LEGACY_SIGNATURE_SIZE, SIGNATURE_SIZE

CUBE = np.array([0.0, 0.0, 0.82])


def _pick(name: str, *, backtrack: float = 0.0, regrasp: bool = False, relift: bool = False, stop: int = 0,
          idle: int = 0, speed: float = 1.0, hover: float = 0.1, shake: float = 0.0, drop: float = 0.0, rng=None,
          label=None) -> Demo:
    """A hand that reaches a cube from 0.3 m away, closes, and lifts it 0.1 m, with the faults asked for: `stop`
    frames held on the cube once closed, `idle` frames held half-way there. With `drop`, the cube starts that high
    above its surface and falls onto it in the first frames, as robosuite places objects."""
    rng = rng or np.random.default_rng(0)
    start = CUBE + np.array([-0.3, 0.0, hover])
    reach_steps = max(int(40 / speed), 4)
    reach = [start + (CUBE - start) * s for s in np.linspace(0, 1, reach_steps)]
    reach = reach[: reach_steps // 2] + [reach[reach_steps // 2]] * idle + reach[reach_steps // 2:]
    if backtrack:  # back off along the way and come again
        back = [reach[-1] + (start - CUBE) * backtrack * s for s in np.linspace(0, 1, 10)]
        reach += back + back[::-1]
    hand = list(reach) + [CUBE] * (stop + 5)
    obj = [CUBE] * len(hand)
    obj[:3] = [CUBE + [0, 0, drop * (1 - s)] for s in np.linspace(0, 1, 4)[:3]]
    grip = [-1.0] * len(reach) + [1.0] * (stop + 5)
    if regrasp:  # open and close again on the spot
        hand += [CUBE] * 6
        obj += [CUBE] * 6
        grip += [-1.0] * 3 + [1.0] * 3
    heights = list(np.linspace(0, 0.1, 20))
    if relift:  # set it down and lift it again
        heights += list(np.linspace(0.1, 0.0, 10)) + list(np.linspace(0.0, 0.1, 10))
    for h in heights:
        hand.append(CUBE + [0, 0, h])
        obj.append(CUBE + [0, 0, h])
        grip.append(1.0)
    hand = np.array(hand) + shake * rng.normal(size=(len(hand), 3))
    actions = np.zeros((len(hand), 7))
    actions[:-1, :3] = np.clip(np.diff(hand, axis=0) * 20, -1, 1)
    actions[:, -1] = grip
    # as robosuite's Lift lays out `object`: the cube's position, its quaternion, the cube relative to the hand
    obj = np.array(obj)
    objects = np.concatenate([obj, np.zeros((len(obj), 4)), obj - hand], axis=1)
    return Demo(name, {"robot0_eef_pos": hand, "object": objects}, actions, label)


def _cue(demo: Demo, name: str) -> float:
    return float(task_cues(demo)[CUES.index(name)])


def test_stalls_count_a_pause_mid_task_however_the_hand_trembles_and_not_the_hold_at_a_grasp():
    """A hand that pauses on its way for 30 frames (1.5 s) stalls, trembling or not; the speed-based stop cue
    misses the trembling one, whose hand never slows below 1 cm/s. Holding on the cube after closing, every
    person's habit, a slow but steady reach, and a hand held back while its commands push on are no stall."""
    clean, paused = _pick("clean"), _pick("p", idle=30)
    trembling = _pick("t", idle=30, shake=0.002)
    assert _cue(clean, "stalls") == _cue(_pick("s", stop=30), "stalls") == _cue(_pick("v", speed=0.2), "stalls") == 0
    assert -30 <= _cue(paused, "stalls") <= -15 and _cue(paused, "long_stops") < 0
    assert _cue(trembling, "stalls") <= -15 and _cue(trembling, "long_stops") == 0
    assert _cue(_pick("habit", idle=8), "stalls") == 0  # a brief habitual pause
    assert _cue(_pick("ts", stop=30, shake=0.002), "stalls") == 0
    # held still while the commands push on towards the cube: blocked, not pausing
    blocked = _pick("b", idle=30)
    blocked.actions[20:50, :3] = blocked.actions[10, :3]
    assert _cue(blocked, "stalls") == 0


def test_each_fault_lowers_its_own_cue():
    clean = _pick("clean")
    assert _cue(_pick("b", backtrack=0.5), "reach_backtrack") < _cue(clean, "reach_backtrack")
    assert _cue(_pick("b", backtrack=0.5), "path_ratio") < _cue(clean, "path_ratio")
    assert _cue(_pick("r", regrasp=True), "regrasps") == _cue(clean, "regrasps") - 1 == -1
    assert _cue(_pick("l", relift=True), "height_swings") == _cue(clean, "height_swings") - 2
    assert _cue(_pick("s", stop=30), "long_stops") < _cue(_pick("s", stop=5), "long_stops") == 0
    assert _cue(_pick("s", stop=30), "length") < _cue(clean, "length")


def test_an_object_that_settles_as_the_demo_begins_has_not_been_moved_by_the_hand():
    """robosuite puts objects a little above their surface, so they drop in a demo's first frames (1.2 cm in Lift,
    6 cm in Square). The reach runs until the hand moves the object, not until it lands: a reach that backs off
    scores as low on reach backtracking as without the drop, and a clean one as high."""
    for drop in (0.012, 0.06):
        assert task_cues(_pick("c", drop=drop)) == pytest.approx(task_cues(_pick("c")))
        backing = _cue(_pick("b", backtrack=0.5, drop=drop), "reach_backtrack")
        assert backing == pytest.approx(_cue(_pick("b", backtrack=0.5), "reach_backtrack"))
        assert backing < _cue(_pick("c", drop=drop), "reach_backtrack") - 0.4


def _wandering_carry(demo: Demo, amplitude: float, frames: int = 60) -> Demo:
    """`demo` with the lifted object then carried on for `frames` frames, rising and sinking by `amplitude`."""
    hand, obj = demo.obs["robot0_eef_pos"], demo.obs["object"]
    wander = amplitude * np.sin(np.linspace(0, 6 * np.pi, frames))[:, None] * [0, 0, 1]
    hand_tail, obj_tail = hand[-1] + wander, np.c_[obj[-1, :3] + wander, np.zeros((frames, 7))]
    actions = np.r_[demo.actions, np.tile(demo.actions[-1], (frames, 1))]
    return Demo(demo.name, {"robot0_eef_pos": np.r_[hand, hand_tail], "object": np.r_[obj, obj_tail]}, actions)


def test_relifts_count_the_object_leaving_its_surface_not_a_carried_objects_wander():
    """A trembling hand carrying the object high rises and sinks by a few cm: `height_swings` counts that as
    lifts and lowerings, `relifts` does not; setting the object down and lifting it again counts in both."""
    clean = _pick("clean")
    wandering = _wandering_carry(clean, 0.02)
    assert _cue(wandering, "height_swings") < _cue(clean, "height_swings") - 4
    assert _cue(wandering, "relifts") == _cue(clean, "relifts") == -1  # the one lift
    assert _cue(_pick("l", relift=True), "relifts") == _cue(clean, "relifts") - 2


def _hand_first(demo: Demo) -> Demo:
    """The same demo with its `object` observation laid out as robosuite 1.5.1's Square and Can lay it out: the
    object's offset from the hand in the hand's frame (here turned about z), its quaternion, then the object's
    own position and quaternion."""
    obj, hand = demo.obs["object"][:, :3], demo.obs["robot0_eef_pos"]
    turn = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    quat = np.tile([0.0, 0.0, 0.0, 1.0], (demo.length, 1))
    layout = np.concatenate([(obj - hand) @ turn.T, quat, obj, quat], axis=1)
    return Demo(demo.name, {**demo.obs, "object": layout}, demo.actions, demo.label)


def _pushed(demo: Demo) -> Demo:
    """The same demo with the object pushed along by the hand for the last 15 frames of its reach, as Lift
    lays it out (the cube, its quaternion, then the cube relative to the gripper)."""
    obj, hand = demo.obs["object"][:, :3].copy(), demo.obs["robot0_eef_pos"]
    grasp = int(np.argmax(demo.actions[:, -1] > 0))
    obj[grasp - 15 : grasp] += np.linspace(0, 0.2, 15)[:, None] * np.array([0.0, 1.0, 0.0])
    obj[grasp:] += np.array([0.0, 0.2, 0.0])
    quat = np.tile([0.0, 0.0, 0.0, 1.0], (demo.length, 1))
    return Demo(demo.name, {**demo.obs, "object": np.concatenate([obj, quat, obj - hand], axis=1)}, demo.actions)


@pytest.mark.parametrize("faults", [{}, {"backtrack": 0.5}, {"relift": True, "regrasp": True}])
def test_the_object_is_found_where_the_task_puts_it_in_the_object_observation(faults):
    """Square and Can files made with robosuite 1.5 start `object` with the object's offset from the hand:
    read as the object's position, that moves with the hand and every object cue measures the hand instead.
    The cues and the style signature find the object's own position, whichever layout the file has, and an
    object pushed before the grasp is still told from its offset from the hand."""
    lift = _pick("p", **faults)
    square = _hand_first(lift)
    np.testing.assert_array_equal(object_position(square), lift.obs["object"][:, :3])
    np.testing.assert_array_equal(object_position(lift), lift.obs["object"][:, :3])
    np.testing.assert_allclose(task_cues(square), task_cues(lift))
    np.testing.assert_allclose(signatures_of([square], "robot0_eef_pos"), signatures_of([lift], "robot0_eef_pos"))
    pushed = _pushed(lift)
    np.testing.assert_array_equal(object_position(pushed), pushed.obs["object"][:, :3])
    assert object_position(Demo("bare", {"robot0_eef_pos": lift.obs["robot0_eef_pos"]}, lift.actions)) is None


def test_without_the_object_the_object_cues_are_zero_and_the_hand_key_may_be_another():
    demo = _pick("clean", backtrack=0.5)
    bare = Demo("bare", {"pos": demo.obs["robot0_eef_pos"]}, demo.actions)
    assert position_key(("pos", "other")) == "pos" and position_key(("x", "robot0_eef_pos")) == "robot0_eef_pos"
    cues = dict(zip(CUES, task_cues(bare, "pos")))
    assert cues["reach_backtrack"] == cues["height_swings"] == cues["path_ratio"] == 0.0
    assert cues["length"] == -bare.length
    with pytest.raises(ValueError, match="robot0_eef_pos"):
        task_cues(bare)


def test_the_labels_weigh_the_cues_and_switch_off_one_that_contradicts_them():
    """Known: good demos back off least but are the longest (slow and careful). Length then contradicts the
    labels: it gets no weight, and backtracking ranks new demos whatever their length."""
    known = ([_pick(f"g{i}", backtrack=0.0, speed=0.5 + 0.05 * i, label="good") for i in range(4)]
             + [_pick(f"b{i}", backtrack=0.6 + 0.1 * i, speed=2.0, label="bad") for i in range(4)])
    weights = CueWeights.fit(np.array([task_cues(d) for d in known]), [d.label for d in known])
    by_name = dict(zip(CUES, weights.weights))
    assert by_name["reach_backtrack"] > 0 and by_name["length"] == 0.0
    assert np.all(weights.weights >= 0)
    new = [_pick("fast_clean", speed=2.0), _pick("slow_faulty", backtrack=0.8, speed=0.5)]
    fast_clean, slow_faulty = weights(np.array([task_cues(d) for d in new]))
    assert fast_clean > slow_faulty


def test_cue_weights_that_chance_explains_as_well_are_not_used():
    """Cues that follow the labels (backtracking sets them) pass the permutation check; the same cues under
    labels that have nothing to do with them get some weight by chance, and the check, where asked for
    (cue_significance 0.05; the default, 1, counts every weight), keeps them out of the score: a ranked demo's
    cues then do not move its score at all."""
    rng = np.random.default_rng(3)
    levels = ["good", "okay", "bad"] * 6
    faults = {"good": 0.0, "okay": 0.4, "bad": 0.8}
    known = [_pick(f"d{i}", backtrack=faults[label] + rng.uniform(0, 0.1), rng=rng, label=label)
             for i, label in enumerate(levels)]
    cues = np.array([task_cues(d) for d in known])
    followed = CueWeights.fit(cues, levels)
    assert followed.usable(0.05) and followed.p_value <= 0.02
    noise = np.random.default_rng(1).normal(size=cues.shape)  # cues that no label follows (p 0.25 with 10 cues)
    chance = CueWeights.fit(noise, levels)
    assert chance.weights.any() and not chance.usable(0.05) and chance.usable(1.0)

    evidence = LabelledEvidence(None, [], {"level": chance})  # weights as a saved model holds them
    ranked = [_pick("clean", rng=rng), _pick("faulty", backtrack=0.8, rng=rng)]
    config = L2DConfig(obs_keys=("robot0_eef_pos",), cue_view="level", propagation=0.0, critic_gate=False,
                       cue_significance=0.05, ignored_cues=())
    critic = np.array([0.0, 0.0])
    np.testing.assert_array_equal(combine(config, ranked, critic, evidence), critic)
    assert combine(config.replace(cue_significance=1.0), ranked, critic, evidence).std() > 0


def test_held_out_accuracy_tells_a_cue_that_carries_to_a_new_person_from_one_that_only_fits_three():
    """One person per level, as in MH data. A fault count rises with the level in every person; a style
    number is each person's own (the expert highest, the novice in the middle, the okay person lowest), so it
    fits all three labelled people's order only in part, and fitted on two of them it misplaces the third. The
    held-out accuracy says so; with two levels it cannot be measured."""
    rng = np.random.default_rng(4)
    rank = np.repeat([0, 1, 2], 12)
    faults = rank + rng.normal(0, 0.3, rank.size)
    style = np.array([5.0, 0.0, 3.0])[rank] + rng.normal(0, 0.3, rank.size)
    carries = held_out_accuracy(np.c_[-faults], rank)
    misleads = held_out_accuracy(np.c_[style], rank)
    assert carries > 0.95 and misleads < 0.6
    assert np.isnan(held_out_accuracy(np.c_[-faults], np.repeat([0, 2], 18)))
    weights = CueWeights.fit(np.c_[-faults, style], [("good", "okay", "bad")[r] for r in rank])
    assert weights.held_out == held_out_accuracy(np.c_[-faults, style], rank)


def test_the_validated_view_is_the_one_whose_weights_carry_to_a_held_out_level():
    def weights(held_out):
        return CueWeights(np.zeros(1), np.ones(1), np.ones(1), 0.01, held_out)

    fitted = {"level": weights(0.9), "shortfall": weights(0.7), "both": weights(0.8), "spread": weights(0.99)}
    assert chosen_view("validated", fitted) == "level"  # spread is not among the views it chooses from
    assert chosen_view("validated", {**fitted, "level": weights(np.nan)}) == "both"
    assert chosen_view("validated", {v: weights(np.nan) for v in fitted}) == VALIDATED_VIEWS[0]
    assert chosen_view("shortfall", fitted) == "shortfall"


def test_a_fit_on_shuffled_labels_rarely_passes_the_check():
    """Over many label sets drawn at random for cues that carry no signal, about 5% pass at 0.05."""
    rng = np.random.default_rng(4)
    cues = rng.normal(size=(18, len(CUES)))
    passed = [CueWeights.fit(cues, list(rng.permutation(["good", "okay", "bad"] * 6))).usable(0.05)
              for _ in range(40)]
    assert sum(passed) <= 6  # 2 expected; 6 or more of 40 has a chance under 0.5% at a true 5%


def _person(prefix: str, count: int, rng, label=None, **style) -> list[Demo]:
    return [_pick(f"{prefix}_{i}", rng=rng, label=label, **style) for i in range(count)]


def test_one_persons_demos_are_each_others_style_neighbours():
    rng = np.random.default_rng(1)
    people = {"slow_high": {"speed": 0.6, "hover": 0.14}, "fast_low": {"speed": 1.8, "hover": 0.04},
              "shaky": {"speed": 1.0, "hover": 0.09, "shake": 0.004}}
    demos, owner = [], []
    for name, style in people.items():
        for i in range(6):
            demos.append(_pick(f"{name}_{i}", rng=rng, backtrack=rng.uniform(0, 0.3), **style))
            owner.append(name)
    signatures = signatures_of(demos, "robot0_eef_pos")
    assert signatures.shape == (18, SIGNATURE_SIZE) and np.isfinite(signatures).all()
    graph = neighbour_graph(signatures, 3).toarray()
    same = [owner[i] == owner[j] for i in range(18) for j in range(18) if graph[i, j] > 0]
    assert np.mean(same) > 0.9
    np.testing.assert_allclose(graph.sum(axis=1), 1.0)
    assert np.all(np.diag(graph) == 0)


def test_a_signature_holds_the_persons_habits_not_what_the_episode_drew():
    """The hand's orientation at the grasp follows the object's, drawn anew each episode: two demos of one
    person that differ only in it have one signature."""
    demo = _pick("p")
    turned = {**demo.obs, "robot0_eef_quat": np.random.default_rng(5).normal(size=(demo.length, 4))}
    np.testing.assert_array_equal(signatures_of([Demo("t", turned, demo.actions)], "robot0_eef_pos"),
                                  signatures_of([demo], "robot0_eef_pos"))


def test_a_model_saved_with_the_longer_signature_scores_as_if_saved_now(tmp_path):
    """A model saved when signatures held LEGACY_SIGNATURE_SIZE numbers loads, its labelled signatures read
    as this version computes them, and ranks with the labels as a model saved now does."""
    rng = np.random.default_rng(11)
    known = _person("good", 4, rng, "good", speed=0.7) + _person("bad", 4, rng, "bad", speed=1.6, shake=0.003)
    new = _person("a", 4, rng, speed=0.7) + _person("b", 4, rng, speed=1.6, shake=0.003)
    model = L2D(_config()).fit(known)
    model.save(tmp_path)
    arrays = dict(np.load(tmp_path / "arrays.npz"))
    styles = arrays["labeled_styles"]
    old = np.zeros((len(styles), LEGACY_SIGNATURE_SIZE))
    kept = [j for j in range(LEGACY_SIGNATURE_SIZE) if j not in LEGACY_DROPPED]
    old[:, kept] = styles
    old[:, list(LEGACY_DROPPED)] = rng.normal(size=(len(styles), len(LEGACY_DROPPED)))
    arrays["labeled_styles"] = old
    np.savez(tmp_path / "arrays.npz", **arrays)
    loaded = L2D.load(tmp_path)
    assert loaded.evidence.styles.shape == (len(known), SIGNATURE_SIZE)
    np.testing.assert_allclose([s.score for s in loaded.score(new)], [s.score for s in model.score(new)])


def test_propagation_pools_a_persons_evidence():
    """Two people, one better, each demo's own score noisy: pooled over style neighbours, every demo of the
    better person comes first. Spreading 0 gives the standardised scores back."""
    rng = np.random.default_rng(2)
    centres = {"a": rng.normal(size=SIGNATURE_SIZE) * 3, "b": rng.normal(size=SIGNATURE_SIZE) * 3}
    owner = ["a"] * 10 + ["b"] * 10
    signatures = np.array([centres[o] + 0.1 * rng.normal(size=SIGNATURE_SIZE) for o in owner])
    prior = np.array([0.5 if o == "a" else 0.0 for o in owner]) + rng.normal(0, 0.6, len(owner))
    alone = propagate(prior, signatures, beta=0.0, neighbours=5)
    np.testing.assert_allclose(alone, (prior - prior.mean()) / prior.std())
    assert [owner[i] for i in np.argsort(-alone)] != ["a"] * 10 + ["b"] * 10  # the noisy scores alone mix them
    spread = propagate(prior, signatures, beta=0.9, neighbours=5)
    assert [owner[i] for i in np.argsort(-spread)] == ["a"] * 10 + ["b"] * 10


def test_a_few_edges_to_a_worse_person_do_not_pull_a_good_person_below_an_okay_one():
    """Three people, each a tight cluster of signatures; the good one sits between the okay and the bad one,
    nearer the bad, so a few of its demos' neighbours are the bad person's. The fixed point at beta 0.97 follows
    the graph's connected parts: the good person is pulled towards the bad one, below the okay person, whose
    demos have no edge out (zoo Square world 10). A few steps of neighbour means keep each person's level."""
    rng = np.random.default_rng(4)
    direction = rng.normal(size=SIGNATURE_SIZE)
    direction /= np.linalg.norm(direction)
    centres = {"okay": -6.0 * direction, "good": 0.0 * direction, "bad": 3.5 * direction}
    owner = np.array(["good"] * 20 + ["okay"] * 20 + ["bad"] * 20)
    signatures = np.array([centres[o] + 0.3 * rng.normal(size=SIGNATURE_SIZE) for o in owner])
    level = {"good": 0.7, "okay": 0.5, "bad": -0.9}
    prior = np.array([level[o] for o in owner]) + rng.normal(0, 0.2, len(owner))
    graph = neighbour_graph(signatures, 5).toarray()
    crossing = graph[owner == "good"][:, owner == "bad"].sum() / (owner == "good").sum()
    assert 0 < crossing < 0.1 and graph[owner == "okay"][:, owner != "okay"].sum() == 0

    def mean_of(values: np.ndarray, person: str) -> float:
        return float(values[owner == person].mean())

    fixed = propagate(prior, signatures, beta=0.97, neighbours=5)
    assert mean_of(fixed, "good") < mean_of(fixed, "okay")
    stepped = propagate(prior, signatures, beta=0.97, neighbours=5, steps=8)
    assert mean_of(stepped, "good") > mean_of(stepped, "okay") > mean_of(stepped, "bad")


def test_label_anchors_pull_a_labelled_persons_unlabelled_demos_to_the_label():
    """A person labelled bad whose unlabelled demos score best on their own: anchored, they fall below the
    average and behind every demo of the best unlabelled person."""
    rng = np.random.default_rng(2)
    centres = {k: rng.normal(size=SIGNATURE_SIZE) * 3 for k in "abc"}
    owner = ["a"] * 10 + ["b"] * 10 + ["c"] * 5
    signatures = np.array([centres[o] + 0.1 * rng.normal(size=SIGNATURE_SIZE) for o in owner])
    prior = np.array([1.0 if o == "a" else 0.0 if o == "b" else 2.0 for o in owner]) + rng.normal(0, 0.6, 25)
    labeled = np.array([centres["c"] + 0.1 * rng.normal(size=SIGNATURE_SIZE) for _ in range(5)])
    free = propagate(prior, signatures, beta=0.97, neighbours=4)
    assert [owner[i] for i in np.argsort(-free)][:5] == ["c"] * 5
    anchored = propagate(prior, signatures, beta=0.97, neighbours=4, anchors=(labeled, ["bad"] * 5))
    assert [owner[i] for i in np.argsort(-anchored)][:10] == ["a"] * 10
    assert anchored[np.array(owner) == "c"].max() < 0


def _config(**changes) -> L2DConfig:
    return L2DConfig(obs_keys=("robot0_eef_pos", "object"), tremor_pairs=0.0, segment_length=16,
                     contrastive_steps=5, critic_steps=20, num_segments=400, hidden_size=16, ensemble_size=1,
                     device="cpu", **changes)


def test_new_demos_of_the_labelled_people_rank_by_their_label_and_a_saved_model_scores_the_same(tmp_path):
    rng = np.random.default_rng(3)
    good_person = {"speed": 0.7, "hover": 0.13}
    bad_person = {"speed": 1.6, "hover": 0.05, "shake": 0.003}
    known = _person("good", 4, rng, "good", **good_person) + _person("bad", 4, rng, "bad", **bad_person)
    new = _person("new_good", 4, rng, **good_person) + _person("new_bad", 4, rng, **bad_person)
    model = L2D(_config()).fit(known)
    scores = {s.demo: s.score for s in model.score(new)}
    assert min(scores[f"new_good_{i}"] for i in range(4)) > max(scores[f"new_bad_{i}"] for i in range(4))
    model.save(tmp_path / "model")
    loaded = L2D.load(tmp_path / "model")
    np.testing.assert_allclose([s.score for s in loaded.score(new)], [scores[d.name] for d in new])
    spread = model.config.replace(cue_view="shortfall")  # every view's cue weights are saved
    model.config, loaded.config = spread, spread
    np.testing.assert_allclose([s.score for s in loaded.score(new)], [s.score for s in model.score(new)])
    # scoring-only fields may change after a fit: off, the demo scores are the critic's own again
    model.config = model.config.replace(task_cues=False, propagation=0.0)
    assert [s.score for s in model.score(new)] == [s.mean_critic for s in model.score(new)]


def test_a_fit_runs_the_chance_check_only_when_a_score_asks_for_it_and_a_saved_model_can_still_run_it(tmp_path):
    """The check costs about a second a view at 150 labels and the default (cue_significance 1) reads no
    p-value, so a fit does not run it; a model saved after such a fit still scores under the check, running it on
    the labelled demos' saved cues, and gets what the check on those demos gives."""
    rng = np.random.default_rng(8)
    known = (_person("clean", 6, rng, "good") + _person("backer", 6, rng, "okay", backtrack=0.3)
             + _person("worse", 6, rng, "bad", backtrack=0.8))
    new = _person("new_clean", 4, rng) + _person("new_backer", 4, rng, backtrack=0.6)
    model = L2D(_config(cue_view="level")).fit(known)
    default_scores = [s.score for s in model.score(new)]
    assert model.evidence.fits and not any(w.checked for w in model.evidence.fits.values())  # no shuffling run
    model.save(tmp_path / "model")
    loaded = L2D.load(tmp_path / "model")
    np.testing.assert_allclose([s.score for s in loaded.score(new)], default_scores)
    loaded.config = loaded.config.replace(cue_significance=0.05)
    loaded.score(new)
    checked = loaded.evidence.weights("level", checked=True, ignored=loaded.config.ignored_cues)
    cues = np.array([task_cues(d, "robot0_eef_pos") for d in known])
    cues = np.delete(cues, [CUES.index(name) for name in loaded.config.ignored_cues], axis=1)
    assert checked.p_value == CueWeights.fit(cues, [d.label for d in known]).p_value
    assert checked.usable(0.05)  # backtracking follows these labels: the check keeps it


def test_a_model_saved_before_the_cues_were_kept_scores_with_the_weights_it_saved():
    """Format-3 models saved before the labelled cues were kept hold every view's weights, checked, of the
    cues there were then; they are used as saved, not refitted from cues the model does not have, and leaving
    out a cue they weighed is refused (it would need a refit)."""
    width = len(FIRST_CUES)
    weights = CueWeights(np.zeros(width), np.ones(width), np.eye(width)[0], 0.03, 0.8)
    arrays = {f"cue_{k}": v for k, v in weights.to_arrays().items()}
    arrays.update(labeled_styles=np.zeros((3, SIGNATURE_SIZE)), labeled_ranks=np.array([0, 1, 2]))
    evidence = LabelledEvidence.from_arrays(arrays)
    assert evidence.weights("level", checked=True, ignored=["relifts"]) is evidence.saved["level"]
    with pytest.raises(ValueError, match="train it again"):
        evidence.weights("level", ignored=["length"])
    ranked = DemoCues(np.ones((4, len(CUES))), np.zeros((4, SIGNATURE_SIZE)))
    config = _config(cue_view="level", critic_gate=False, propagation=0.0, ignored_cues=["relifts"])
    assert combine_cues(config, ranked, np.arange(4.0), evidence).shape == (4,)  # reads the cues it knew
    assert evidence.weights("level").p_value == 0.03 and evidence.labels == ["good", "okay", "bad"]
    assert evidence.weights("shortfall") is None  # that model had no such view
    unchecked = {k: v for k, v in arrays.items() if k != "cue_p_value"}  # saved before the check existed
    assert LabelledEvidence.from_arrays(unchecked).weights("level", checked=True).usable(0.05)


def test_a_model_saved_by_the_version_before_relifts_loads_and_scores_with_its_weights(tmp_path):
    """What the version before kept: every view's weights of the eight cues it had, checked, the labelled
    styles and ranks, and a config without `ignored_cues`. It loads, leaves out nothing it had, and scores
    with those weights."""
    rng = np.random.default_rng(10)
    known = _person("good", 4, rng, "good", speed=0.7) + _person("bad", 4, rng, "bad", backtrack=0.5)
    new = _person("a", 4, rng, speed=1.1) + _person("b", 4, rng, backtrack=0.4)
    model = L2D(_config(propagation=0.0, critic_gate=False)).fit(known)  # the cues alone move the scores
    model.save(tmp_path)
    arrays = dict(np.load(tmp_path / "arrays.npz"))
    old = arrays.pop("labeled_cues")[:, : len(FIRST_CUES)]
    weights = CueWeights.fit(events_as_measured(old, arrays["labeled_styles"]), [d.label for d in known])
    arrays.update({f"events_{k}": v for k, v in weights.to_arrays().items()})
    np.savez(tmp_path / "arrays.npz", **arrays)
    meta = json.loads((tmp_path / "model.json").read_text())
    del meta["config"]["ignored_cues"]
    (tmp_path / "model.json").write_text(json.dumps(meta))

    loaded = L2D.load(tmp_path)
    assert loaded.config.ignored_cues == ("relifts",) and loaded.evidence.cue_count == len(FIRST_CUES)
    scores = loaded.score(new)
    ranked = DemoCues.of(new, loaded.config.obs_keys)
    critic = np.array([s.mean_critic for s in scores])
    expected = combine_cues(loaded.config, ranked, critic, LabelledEvidence(None, [], {"events": weights}))
    np.testing.assert_allclose([s.score for s in scores], expected)
    assert not np.allclose(expected, standardised(critic))  # the saved weights did move them


def test_a_ranking_scores_the_same_from_the_demos_cues_as_from_the_demos():
    """What scoring reads of the ranked demos is their cues and styles (DemoCues): kept as arrays, a ranking
    can be scored again without the demos, as bench/zoo.py does."""
    rng = np.random.default_rng(9)
    known = _person("good", 5, rng, "good", speed=0.7) + _person("bad", 5, rng, "bad", backtrack=0.5)
    new = _person("a", 5, rng, speed=1.2) + _person("b", 5, rng, backtrack=0.4, speed=0.9)
    evidence = fit_evidence(known, ("robot0_eef_pos", "object"))
    critic = rng.normal(size=len(new))
    ranked = DemoCues.of(new, ("robot0_eef_pos", "object"))
    for view in ("events", "validated", "blend"):
        config = _config(cue_view=view)
        np.testing.assert_array_equal(combine_cues(config, ranked, critic, evidence),
                                      combine(config, new, critic, evidence))


def test_novelty_tells_labelled_people_from_new_ones_and_gates_the_critic():
    """Ranked demos of the labelled people sit among them (novelty near 1, the critic counts); demos of new
    people sit apart (the critic, which knows only the labelled people's style, counts for nothing)."""
    rng = np.random.default_rng(4)
    people = {name: rng.normal(size=SIGNATURE_SIZE) * 3 for name in "abcdef"}

    def demos_of(names, count):
        return np.array([people[n] + 0.3 * rng.normal(size=SIGNATURE_SIZE) for n in names for _ in range(count)])

    labeled = demos_of("abc", 10)
    familiar = novelty(demos_of("abc", 10), labeled)
    new = novelty(demos_of("def", 10), labeled)
    assert 0.8 < familiar < FAMILIAR_NOVELTY and new > NEW_NOVELTY
    assert critic_weight(familiar) == 1.0 and critic_weight(new) == 0.0
    assert 0.0 < critic_weight((FAMILIAR_NOVELTY + NEW_NOVELTY) / 2) < 1.0
    assert novelty(labeled[:1], labeled) == 1.0  # one ranked demo: nothing to compare with


def test_for_new_people_the_gated_score_follows_the_cues_not_the_critic():
    rng = np.random.default_rng(5)
    known = _person("good", 4, rng, "good", speed=0.7, hover=0.13) + _person("bad", 4, rng, "bad", speed=1.6,
                                                                             hover=0.05, backtrack=0.5)
    evidence = fit_evidence(known, ("robot0_eef_pos", "object"))
    new = [_pick(f"new_{i}", rng=rng, speed=1.1, hover=0.09, shake=0.002, backtrack=b)
           for i, b in enumerate([0.0, 0.1, 0.6, 0.8])]
    critic = np.array([-1.0, -0.5, 0.5, 1.0])  # a critic misled by style: the backtracking demos first
    config = _config(propagation=0.0)
    gated = combine(config, new, critic, evidence)
    ungated = combine(config.replace(critic_gate=False), new, critic, evidence)
    assert list(np.argsort(-gated)[:2]) in ([0, 1], [1, 0])
    assert set(np.argsort(-ungated)[:2]) != {0, 1}


@pytest.mark.parametrize("view", ["spread", "shortfall", "events"])
def test_cues_read_against_a_persons_other_demos_tell_skill_from_style(view):
    """Length is style here: the labelled good person is slow and steady, the bad one fast but now and then
    much slower. New people: a fast steady one (good) and a slow unsteady one (bad). The labels switch length's
    level off (it contradicts them); read against each person's other demos (its spread, or each demo's
    shortfall from the person's better ones), length agrees with the labels and ranks every demo of the steady
    new person first (a clean demo of the unsteady person falls short of nothing: pooled over the person's
    demos, as the default propagation does, its shortfall shows)."""
    rng = np.random.default_rng(6)

    def person(prefix, speeds, label=None):
        return [_pick(f"{prefix}_{i}", rng=rng, label=label, speed=speed, hover=0.1)
                for i, speed in enumerate(speeds)]

    known = person("steady", [0.6] * 10, "good") + person("unsteady", [2.0, 0.8] * 5, "bad")
    new = person("new_steady", [1.5] * 10) + person("new_unsteady", [0.5, 0.25] * 5)
    evidence = fit_evidence(known, ("robot0_eef_pos", "object"))
    assert dict(zip(CUES, evidence.weights("level").weights))["length"] == 0.0
    config = _config(cue_view=view)
    spread = combine(config, new, np.zeros(len(new)), evidence)
    plain = combine(config.replace(cue_view="level"), new, np.zeros(len(new)), evidence)
    steady = slice(0, 10)
    assert spread[steady].min() > np.delete(spread, steady).max()
    assert not plain[steady].min() > np.delete(plain, steady).max()


def test_an_event_a_person_makes_in_every_demo_still_counts_when_read_as_measured():
    """The labelled bad person sets the object down and lifts it again in every demo, a habit; so does one new
    person. Read against the person's better demos the habit vanishes (each demo is as good as that person's
    best), so the shortfall view cannot tell the new habitual relifter from a clean new person; counted as
    measured (the events view), it can, while length is still read against the person's best."""
    rng = np.random.default_rng(7)

    def person(prefix, relift, label=None):
        return [_pick(f"{prefix}_{i}", rng=rng, label=label, relift=relift, speed=rng.uniform(0.8, 1.2))
                for i in range(10)]

    known = person("clean", False, "good") + person("relifter", True, "bad")
    new = person("new_clean", False) + person("new_relifter", True)
    evidence = fit_evidence(known, ("robot0_eef_pos", "object"))
    config = _config(cue_view="events", critic_gate=False, propagation=0.0)
    events = combine(config, new, np.zeros(len(new)), evidence)
    shortfall = combine(config.replace(cue_view="shortfall"), new, np.zeros(len(new)), evidence)
    clean = slice(0, 10)
    assert events[clean].min() > np.delete(events, clean).max()
    assert not shortfall[clean].min() > np.delete(shortfall, clean).max()


def test_every_cue_view_the_config_accepts_is_one_scoring_knows():
    from worker.l2d.config import LIMITS
    from worker.l2d.evidence import CUE_VIEWS

    assert set(LIMITS["cue_view"].choices) == {*CUE_VIEWS, "validated", "blend"}


def test_the_shufflings_fitted_together_are_each_fitted_as_if_alone():
    """The check fits its shufflings in one optimisation; each must reach the weights and the gain it has
    fitted on its own, or the p-value would count fits that stopped early."""
    rng = np.random.default_rng(6)
    rank = np.repeat([0, 1, 2], 10)
    z = rng.normal(size=(30, len(CUES)))
    z[:, 0] -= 2.0 * rank  # one cue follows the labels; the shufflings do not
    shuffled = np.stack([rng.permutation(rank) for _ in range(12)])
    weights, gains = _fit_weights(z, shuffled, WEIGHT_PENALTY)
    for i, ranks in enumerate(shuffled):
        (alone,), (gain,) = _fit_weights(z, ranks[None, :], WEIGHT_PENALTY)
        np.testing.assert_allclose(weights[i], alone, atol=1e-4)
        assert gains[i] == pytest.approx(gain, abs=1e-8)
    (_,), (real,) = _fit_weights(z, rank[None, :], WEIGHT_PENALTY)
    assert real > gains.max()
