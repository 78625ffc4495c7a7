"""L2D end to end, in the order of section 4: features -> segments -> contrastive encoder -> critic -> GMM.

The encoder and critic are trained `ensemble_size` times from different seeds (worker/l2d/ensemble.py); a
segment's score is the members' mean standardised critic score, and the GMM is fitted on those. Two departures
act on the demo scores (evidence.py): label-weighted task cues join them, the critic counting only as far as the
ranked people resemble the labelled ones, and scores spread over style neighbours.

`L2D(config).fit(labeled_demos)` trains; `.rank(demos)` rates any demos with the same obs keys (higher is
better) together with each demo's per-segment scores, from one pass of the critic; `.score(demos)` and
`.timelines(demos)` give either alone; `.save(dir)` / `L2D.load(dir)` keep a trained model so one trained on
one file scores another.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import platform
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, ClassVar, Concatenate, ParamSpec, Protocol, TypeVar

import numpy as np
import torch

from worker.l2d.config import L2DConfig
from worker.l2d.data import (
    Demo,
    DemoScore,
    NotEnoughLabels,
    ProgressFn,
    Scored,
    SegmentScores,
    check_labels,
    labels_of,
)
from worker.l2d.encoder import bfloat16_is_fast
from worker.l2d.ensemble import train_members
from worker.l2d.evidence import LabelledEvidence, combine, fit_evidence
from worker.l2d.features import FeatureSpec, Normalizer
from worker.l2d.gmm import QualityGMM
from worker.l2d.member import Member, build_networks, member_work
from worker.l2d.scoring import (
    critic_scores,
    fraction_good_scores,
    mean_critic_scores,
    rank_features,
    rank_gmm_scores,
    scoring_segments,
    timelines,
)

# 2: an ensemble of members, each with its score offset and scale; 3: cue weights, the labelled demos' styles
FORMAT_VERSION = 3
__all__ = ["L2D", "NotEnoughLabels", "check_labels", "resolve_device", "with_cpu_threads"]


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise ValueError("device 'cuda' asked for, but no CUDA device is available")
    return torch.device(name)


class _Configured(Protocol):
    config: L2DConfig


S = TypeVar("S", bound=_Configured)
P = ParamSpec("P")
R = TypeVar("R")


def with_cpu_threads(method: Callable[Concatenate[S, P], R]) -> Callable[Concatenate[S, P], R]:
    """Run a method with torch's intra-op threads set to `self.config.cpu_threads`, restored afterwards.

    Two threads spin-wait for each other when the cores are busy: `bench/l2d_threads.py` on 2 cores measured a
    contrastive step at 0.29 s with one thread and 2.8 s with two while other processes ran, against 0.23 s and
    0.12 s on an idle machine. The embedded default shares its cores with the API and the simulator, so one
    thread is the default; a dedicated worker may set `cpu_threads=None` (torch's own choice).
    """

    @functools.wraps(method)
    def wrapper(self: S, *args: P.args, **kwargs: P.kwargs) -> R:
        wanted = self.config.cpu_threads
        if not wanted:
            return method(self, *args, **kwargs)
        before = torch.get_num_threads()
        torch.set_num_threads(wanted)
        try:
            return method(self, *args, **kwargs)
        finally:
            torch.set_num_threads(before)

    return wrapper


class L2D:
    """Learning to Discern: a RankingMethod."""

    name = "l2d"

    def __init__(self, config: L2DConfig | None = None):
        self.config = config or L2DConfig()
        self.spec = FeatureSpec.of(self.config)
        self.device = resolve_device(self.config.device)
        self.normalizer: Normalizer | None = None
        self.members: list[Member] = []  # config.ensemble_size encoders and critics, each from its own seed
        self.gmm: QualityGMM | None = None
        self.demo_gmm: QualityGMM | None = None  # the figure-2 variant only
        self.reference_scores: np.ndarray | None = None
        self.labels_seen: dict[str, int] = {}
        self.evidence: LabelledEvidence | None = None  # the labels' cue weights, styles (evidence.py)
        self.history: dict[str, list[float]] = {}

    # -- training
    @with_cpu_threads
    def fit(self, labeled: Sequence[Demo], *, progress: ProgressFn | None = None) -> L2D:
        cfg = self.config
        if cfg.precision == "bfloat16" and not bfloat16_is_fast(self.device):
            raise ValueError(f"precision 'bfloat16' asked for, but this machine's {self.device.type} has no bfloat16 "
                             "units (a CPU with AMX or AVX512-BF16, or a CUDA GPU with bfloat16): use 'float32'")
        self.labels_seen = check_labels(labels_of(labeled), cfg.min_demos_per_level)
        total = cfg.ensemble_size * member_work(cfg) + 1

        def report(done: float, message: str) -> None:
            if progress:
                progress(min(done / total, 1.0), message)

        # 1. features: z-normalised with the training demos' statistics, plus position encoding
        self.normalizer = Normalizer.fit([self.spec.raw(d) for d in labeled])
        features = [self.spec.build(d, self.normalizer) for d in labeled]
        # 2-3. each member's contrastive encoder and Bradley-Terry critic (worker/l2d/member.py)
        self.members = train_members(cfg, labeled, self.normalizer, self.device, report)
        self.history = {stage: np.mean([m.history[stage] for m in self.members], axis=0).tolist()
                        for stage in ("contrastive", "critic")}  # the members' mean loss at each step
        # each member's scores standardised by its own on the labelled demos' segments, so they can be averaged
        segments, _ = scoring_segments(features, cfg.segment_length, cfg.gmm_segments_factor)
        for member in self.members:
            raw = critic_scores(member.encoder, member.critic, segments, self.device)
            member.offset, member.scale = float(raw.mean()), float(raw.std()) or 1.0
        # 4. the GMM over the known demos' segment scores
        lines = self._timelines([d.name for d in labeled], features)  # the features built above, not again
        by_label = {label: np.concatenate([line.critic for line, d in zip(lines, labeled) if d.label == label])
                    for label in self.labels_seen}
        self.gmm = QualityGMM.fit(by_label, cfg.seed, monotone=cfg.gmm_assignment == "monotone")
        if cfg.scoring == "rank_gmm":
            self.reference_scores = np.concatenate([line.critic for line in lines])
            ranks = rank_features(lines, self.reference_scores)
            self.demo_gmm = QualityGMM.fit(
                {label: ranks[[d.label == label for d in labeled]] for label in self.labels_seen}, cfg.seed)
        # 5. for the departures on demo scores: the labelled demos' task cues and styles, kept whatever the config
        # says (cheap, and SCORING_FIELDS may be changed after a fit); the cue weights are fitted when a score asks
        self.evidence = fit_evidence(labeled, cfg.obs_keys)
        report(total, "fitted the GMM")
        return self

    # -- scoring
    @with_cpu_threads
    def timelines(self, demos: Sequence[Demo]) -> list[SegmentScores]:
        """Per-segment critic scores and GMM labels of each demo (GMM labels empty before the GMM exists)."""
        if not self.members or self.normalizer is None:
            raise RuntimeError("the model is not trained: call fit() or load() first")
        return self._timelines([d.name for d in demos], [self.spec.build(d, self.normalizer) for d in demos])

    def _timelines(self, names: Sequence[str], features: Sequence[np.ndarray]) -> list[SegmentScores]:
        return timelines(names, features, self.members, self.gmm or _NoGMM(),
                         self.config.segment_length, self.config.gmm_segments_factor, self.device)

    def rank(self, demos: Sequence[Demo]) -> Scored:
        """Each demo's score and the timeline it comes from, the critic run once over the demos' segments."""
        if self.gmm is None:
            raise RuntimeError("the model is not trained: call fit() or load() first")
        if not demos:
            return Scored([], [])
        lines = self.timelines(demos)
        if self.config.scoring == "rank_gmm":
            if self.demo_gmm is None or self.reference_scores is None:
                raise RuntimeError("scoring 'rank_gmm' needs a model fitted with it: fit it again")
            scores = rank_gmm_scores(lines, self.gmm, self.demo_gmm, self.reference_scores)
        elif self.config.scoring == "fraction_good":
            scores = fraction_good_scores(lines, self.gmm)
        else:
            scores = mean_critic_scores(lines, self.gmm)
        return Scored(self._with_departures(demos, scores), lines)

    def score(self, demos: Sequence[Demo]) -> list[DemoScore]:
        return self.rank(demos).scores

    def _with_departures(self, demos: Sequence[Demo], scores: list[DemoScore]) -> list[DemoScore]:
        """The critic's demo scores joined by the weighted task cues and spread over style neighbours
        (evidence.py). Both act on the demos scored together, so a demo's score depends on the company it is
        ranked in, as the unlabelled demos of a dataset are ranked at once."""
        combined = combine(self.config, demos, np.array([s.score for s in scores]), self.evidence)
        return [dataclasses.replace(s, score=float(value)) for s, value in zip(scores, combined)]

    # -- persistence
    def save(self, directory: str | Path) -> Path:
        """Write the model to a directory: weights, GMM(s), normalisation, config, feature keys and versions."""
        if self.gmm is None or self.normalizer is None:
            raise RuntimeError("nothing to save: the model is not trained")
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        torch.save({"members": [{"encoder": m.encoder.state_dict(), "critic": m.critic.state_dict()}
                                for m in self.members]}, directory / "weights.pt")
        arrays: dict[str, Any] = {"mean": self.normalizer.mean, "std": self.normalizer.std,
                                  "member_offset": np.array([m.offset for m in self.members]),
                                  "member_scale": np.array([m.scale for m in self.members])}
        arrays.update({f"gmm_{k}": v for k, v in self.gmm.to_arrays().items()})
        if self.demo_gmm is not None:
            arrays.update({f"demo_gmm_{k}": v for k, v in self.demo_gmm.to_arrays().items()})
            arrays["reference_scores"] = self.reference_scores
        if self.evidence is not None:
            arrays.update(self.evidence.to_arrays())
        np.savez(directory / "arrays.npz", **arrays)
        import sklearn

        meta = {
            "format_version": FORMAT_VERSION,
            "method": self.name,
            "config": self.config.to_json(),
            "feature_width": int(len(self.normalizer.mean) + self.config.position_encoding),
            "labels_seen": self.labels_seen,
            "versions": {"torch": torch.__version__, "numpy": np.__version__, "scikit-learn": sklearn.__version__,
                         "python": platform.python_version()},
        }
        (directory / "model.json").write_text(json.dumps(meta, indent=2))
        return directory

    @staticmethod
    def read_meta(directory: str | Path) -> dict:
        meta_path = Path(directory) / "model.json"
        if not meta_path.exists():
            raise FileNotFoundError(f"{directory} holds no Discern model (no model.json)")
        return json.loads(meta_path.read_text())

    @classmethod
    def load(cls, directory: str | Path, device: str | None = None) -> L2D:
        directory = Path(directory)
        meta = cls.read_meta(directory)
        version = meta.get("format_version")
        if version not in (1, 2, FORMAT_VERSION):
            raise ValueError(f"{directory}: model format {version} is not one this version reads "
                             f"(1 to {FORMAT_VERSION})")
        # models saved before the derivative channels, the tremor pairs, the ensemble, the task cues and
        # propagation existed were trained without them, and those saved before the cue views and the chance
        # check read their cues as measured and unchecked, and those saved before `relifts` never measured it,
        # and those saved before `propagation_steps` spread their scores to the fixed point;
        # from_saved: as trained, not refused by a rule added since
        config = L2DConfig.from_saved({"use_velocities": False, "use_accelerations": False, "tremor_pairs": 0.0,
                                       "gmm_assignment": "most_probable", "ensemble_size": 1, "task_cues": False,
                                       "propagation": 0.0, "cue_view": "level", "cue_significance": 1.0,
                                       "ignored_cues": ["relifts"], "propagation_steps": 0,
                                       **meta["config"]})
        if device is not None:
            config = config.replace(device=device)
        model = cls(config)
        arrays = dict(np.load(directory / "arrays.npz"))
        model.normalizer = Normalizer(arrays["mean"], arrays["std"])
        weights = torch.load(directory / "weights.pt", map_location=model.device, weights_only=True)
        # format 1 held one encoder and critic, whose raw scores the GMM was fitted on
        states = weights["members"] if version > 1 else [weights]
        offsets = arrays.get("member_offset", np.zeros(len(states)))
        scales = arrays.get("member_scale", np.ones(len(states)))
        for state, offset, scale in zip(states, offsets, scales):
            encoder, critic = build_networks(config, meta["feature_width"], model.device)
            encoder.load_state_dict(state["encoder"])
            critic.load_state_dict(state["critic"])
            model.members.append(Member(encoder, critic, float(offset), float(scale)))
        model.gmm = QualityGMM.from_arrays({k[4:]: v for k, v in arrays.items() if k.startswith("gmm_")})
        if "reference_scores" in arrays:
            model.demo_gmm = QualityGMM.from_arrays(
                {k[9:]: v for k, v in arrays.items() if k.startswith("demo_gmm_")})
            model.reference_scores = arrays["reference_scores"]
        model.evidence = LabelledEvidence.from_arrays(arrays)
        model.labels_seen = meta["labels_seen"]
        return model


class _NoGMM:
    """Stands in before the GMM is fitted: every segment unlabelled."""

    component_labels: ClassVar[list[str]] = []

    def assign(self, values: np.ndarray) -> list[str]:
        return [""] * len(values)
