"""L2D's ensemble: its score is its members' mean standardised score, members come out the same whether they
train in turn or in processes of their own, a stop from the progress callback stops the processes, a member's
failure fails the fit, and models saved before the ensemble existed still load and score as they did."""

from __future__ import annotations

import json
import multiprocessing

import numpy as np
import pytest
import torch

from worker.l2d.config import L2DConfig
from worker.l2d.data import Demo
from worker.l2d.encoder import bfloat16_is_fast
from worker.l2d.member import member_seed
from worker.l2d.pipeline import L2D
from worker.l2d.scoring import critic_scores, scoring_segments


def _demos() -> list[Demo]:
    rng = np.random.default_rng(0)

    def demo(i: int, label: str, shake: float) -> Demo:
        t = np.linspace(0, 1, 60)[:, None]
        x = np.hstack([t, t ** 2, np.sin(3 * t)]) + shake * rng.normal(size=(60, 3))
        return Demo(f"demo_{i}", {"x": x}, rng.normal(size=(60, 2)), label)

    return [demo(i, label, s) for i, (label, s) in enumerate([("good", 0.01), ("okay", 0.1), ("bad", 0.3)] * 3)]


DEMOS = _demos()
CONFIG = L2DConfig(obs_keys=("x",), tremor_key="x", segment_length=16, contrastive_steps=5, critic_steps=10,
                   num_segments=500, hidden_size=16, device="cpu", ensemble_size=2, ensemble_processes=1)


def test_member_zero_keeps_the_seed_and_ensembles_of_two_seeds_share_no_member():
    assert member_seed(7, 0) == 7
    assert member_seed(7, 3) == member_seed(7, 3)
    of_seed = {seed: {member_seed(seed, i) for i in range(5)} for seed in (0, 1)}
    assert len(of_seed[0]) == len(of_seed[1]) == 5
    assert not of_seed[0] & of_seed[1]


def test_the_ensemble_scores_a_segment_by_its_members_mean_standardised_score():
    ensemble = L2D(CONFIG).fit(DEMOS)
    singles = [L2D(CONFIG.replace(seed=member_seed(CONFIG.seed, i), ensemble_size=1)).fit(DEMOS) for i in range(2)]
    together = np.concatenate([line.critic for line in ensemble.timelines(DEMOS)])
    alone = [np.concatenate([line.critic for line in single.timelines(DEMOS)]) for single in singles]
    assert together == pytest.approx(np.mean(alone, axis=0), abs=1e-5)
    # standardised on the labelled demos' segments: each member's scores there have mean 0 and spread 1
    for single in alone:
        assert single.mean() == pytest.approx(0.0, abs=1e-5) and single.std() == pytest.approx(1.0, abs=1e-4)
    assert not np.allclose(alone[0], alone[1])  # the members differ, or the ensemble would be pointless


def test_members_trained_in_processes_are_the_members_trained_in_turn():
    in_turn = L2D(CONFIG).fit(DEMOS)
    fractions: list[float] = []
    side_by_side = L2D(CONFIG.replace(ensemble_processes=2)).fit(DEMOS, progress=lambda f, m: fractions.append(f))
    assert [s.score for s in side_by_side.score(DEMOS)] == [s.score for s in in_turn.score(DEMOS)]
    assert fractions == sorted(fractions) and fractions[-1] == 1.0
    assert not multiprocessing.active_children()


def test_a_stop_from_the_progress_callback_stops_the_member_processes():
    class Stop(Exception):
        pass

    def stop(fraction: float, message: str) -> None:
        raise Stop(message)

    slow = CONFIG.replace(ensemble_processes=2, contrastive_steps=100_000)
    with pytest.raises(Stop, match="member"):
        L2D(slow).fit(DEMOS, progress=stop)
    assert not multiprocessing.active_children()


def test_a_member_that_fails_or_dies_in_its_process_fails_the_fit():
    from worker.l2d.ensemble import MemberDied

    in_processes = CONFIG.replace(ensemble_processes=2)
    one_per_level = [d for d in DEMOS if d.name in ("demo_0", "demo_1", "demo_2")]
    with pytest.raises(ValueError, match="S1 needs two quality sets"):  # raised in the member's process
        L2D(in_processes.replace(min_demos_per_level=1)).fit(one_per_level)

    def kill_the_members(fraction: float, message: str) -> None:
        for child in multiprocessing.active_children():
            child.kill()

    with pytest.raises(MemberDied, match="stopped without a result"):
        L2D(in_processes.replace(contrastive_steps=100_000)).fit(DEMOS, progress=kill_the_members)
    assert not multiprocessing.active_children()


def test_an_ensemble_saves_and_loads_with_the_same_scores(tmp_path):
    model = L2D(CONFIG).fit(DEMOS)
    loaded = L2D.load(model.save(tmp_path))
    assert len(loaded.members) == 2
    assert [s.score for s in loaded.score(DEMOS)] == [s.score for s in model.score(DEMOS)]


@pytest.mark.skipif(not bfloat16_is_fast(torch.device("cpu")), reason="this CPU has no bfloat16 units")
def test_a_bfloat16_model_saves_and_loads_with_its_precision_and_scores(tmp_path):
    model = L2D(CONFIG.replace(precision="bfloat16")).fit(DEMOS)
    loaded = L2D.load(model.save(tmp_path))
    assert loaded.config.precision == "bfloat16"
    assert [m.encoder.precision for m in loaded.members] == ["bfloat16", "bfloat16"]
    assert [s.score for s in loaded.score(DEMOS)] == [s.score for s in model.score(DEMOS)]
    as_float32 = L2D(CONFIG).fit(DEMOS)
    assert [s.score for s in as_float32.score(DEMOS)] != [s.score for s in model.score(DEMOS)]


@pytest.mark.skipif(bfloat16_is_fast(torch.device("cpu")), reason="this CPU has bfloat16 units")
def test_bfloat16_is_refused_before_training_where_the_cpu_has_no_bfloat16():
    with pytest.raises(ValueError, match="precision 'bfloat16' asked for, but this machine's cpu has no bfloat16"):
        L2D(CONFIG.replace(precision="bfloat16")).fit(DEMOS)


def test_a_model_saved_before_the_ensemble_loads_as_one_member_on_raw_scores(tmp_path):
    model = L2D(CONFIG.replace(ensemble_size=1)).fit(DEMOS)
    model.save(tmp_path)
    # rewrite it the way format 1 stored a model: one encoder and critic, no member offsets, no ensemble_size
    member = model.members[0]
    torch.save({"encoder": member.encoder.state_dict(), "critic": member.critic.state_dict()}, tmp_path / "weights.pt")
    arrays = dict(np.load(tmp_path / "arrays.npz"))
    np.savez(tmp_path / "arrays.npz", **{k: v for k, v in arrays.items() if not k.startswith("member_")})
    meta = json.loads((tmp_path / "model.json").read_text())
    meta["format_version"] = 1
    del meta["config"]["ensemble_size"]
    (tmp_path / "model.json").write_text(json.dumps(meta))

    loaded = L2D.load(tmp_path)
    assert loaded.config.ensemble_size == 1 and len(loaded.members) == 1
    features = [model.spec.build(d, model.normalizer) for d in DEMOS]
    segments, _ = scoring_segments(features, CONFIG.segment_length, CONFIG.gmm_segments_factor)
    raw = critic_scores(member.encoder, member.critic, segments, torch.device("cpu"))
    assert np.concatenate([line.critic for line in loaded.timelines(DEMOS)]) == pytest.approx(raw, abs=1e-6)


def test_a_model_of_an_unknown_format_is_refused(tmp_path):
    L2D(CONFIG.replace(ensemble_size=1)).fit(DEMOS).save(tmp_path)
    meta = json.loads((tmp_path / "model.json").read_text())
    meta["format_version"] = 99
    (tmp_path / "model.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="model format 99"):
        L2D.load(tmp_path)


def test_members_train_all_at_once_up_to_two_per_core_then_in_rounds_of_one_per_core():
    from worker.l2d.ensemble import processes_for

    cpu = torch.device("cpu")
    # three members on two cores side by side: done in 1.5 members' time, not 2 in rounds of two
    assert processes_for(CONFIG.replace(ensemble_size=3, ensemble_processes=None), cpu, cores=2) == 3
    assert processes_for(CONFIG.replace(ensemble_size=4, ensemble_processes=None), cpu, cores=2) == 4
    assert processes_for(CONFIG.replace(ensemble_size=9, ensemble_processes=None), cpu, cores=2) == 2
    assert processes_for(CONFIG.replace(ensemble_size=3, ensemble_processes=2), cpu, cores=2) == 2
    assert processes_for(CONFIG.replace(ensemble_size=1, ensemble_processes=None), cpu, cores=2) == 1
    assert processes_for(CONFIG.replace(ensemble_size=3, ensemble_processes=None), torch.device("meta"), cores=2) == 1


def test_progress_weighs_the_contrastive_steps_by_their_cost_so_the_time_left_is_not_tripled():
    from worker.l2d.member import member_work

    config = CONFIG.replace(ensemble_size=1, contrastive_steps=40, critic_steps=80)
    seen: list[tuple[float, str]] = []
    L2D(config).fit(DEMOS, progress=lambda fraction, message: seen.append((fraction, message)))
    last_contrastive = max(f for f, m in seen if m.startswith("contrastive step 40/40"))
    # counted in steps, the encoder's 40 of 120 would say a third; they are most of the work
    assert last_contrastive > 0.8
    assert [f for f, _ in seen] == sorted(f for f, _ in seen) and seen[-1][0] == 1.0
    assert member_work(config.replace(train_encoder_with_critic=True)) > member_work(config)
