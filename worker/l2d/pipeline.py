"""L2D end to end, in the order of section 4: features -> segments -> contrastive encoder -> critic -> GMM.

`L2D(config).fit(labeled_demos)` trains; `.score(demos)` rates any demos with the same obs keys (higher is
better); `.timelines(demos)` gives each demo's per-segment scores; `.save(dir)` / `L2D.load(dir)` keep a trained
model so one trained on one file scores another.
"""

from __future__ import annotations

import functools
import json
import platform
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from worker.l2d.config import L2DConfig
from worker.l2d.contrastive import SegmentPool, TripletSampler, train_encoder
from worker.l2d.critic import QualityCritic, bradley_terry_loss
from worker.l2d.data import RANK, Demo, DemoScore, NotEnoughLabels, ProgressFn, check_labels
from worker.l2d.encoder import SegmentEncoder
from worker.l2d.features import FeatureSpec, Normalizer
from worker.l2d.gmm import QualityGMM
from worker.l2d.scoring import (
    SegmentScores,
    fraction_good_scores,
    mean_critic_scores,
    rank_features,
    rank_gmm_scores,
    timelines,
)
from worker.l2d.segments import SegmentBank
from worker.l2d.tremor import with_tremor

FORMAT_VERSION = 1
__all__ = ["L2D", "NotEnoughLabels", "check_labels", "resolve_device", "with_cpu_threads"]


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise ValueError("device 'cuda' asked for, but no CUDA device is available")
    return torch.device(name)


def with_cpu_threads(method):
    """Run a method with torch's intra-op threads set to `self.config.cpu_threads`, restored afterwards.

    Two threads spin-wait for each other when the cores are busy: `bench/l2d_threads.py` on 2 cores measured a
    contrastive step at 0.29 s with one thread and 2.8 s with two while other processes ran, against 0.23 s and
    0.12 s on an idle machine. The embedded default shares its cores with the API and the simulator, so one
    thread is the default; a dedicated worker may set `cpu_threads=None` (torch's own choice).
    """

    @functools.wraps(method)
    def wrapper(self, *args, **kwargs):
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
        self.encoder: SegmentEncoder | None = None
        self.critic: QualityCritic | None = None
        self.gmm: QualityGMM | None = None
        self.demo_gmm: QualityGMM | None = None  # the figure-2 variant only
        self.reference_scores: np.ndarray | None = None
        self.labels_seen: dict[str, int] = {}
        self.history: dict[str, list[float]] = {}

    # -- training
    def _build(self, width: int) -> None:
        cfg = self.config
        torch.manual_seed(cfg.seed)
        self.encoder = SegmentEncoder(width, cfg.hidden_size, cfg.embedding_size, cfg.attention_heads).to(self.device)
        self.critic = QualityCritic(cfg.embedding_size).to(self.device)

    @with_cpu_threads
    def fit(self, labeled: Sequence[Demo], *, progress: ProgressFn | None = None) -> L2D:
        cfg = self.config
        self.labels_seen = check_labels(labeled, cfg.min_demos_per_level)
        if cfg.tremor_pairs > 0 and cfg.tremor_key not in cfg.obs_keys:
            raise ValueError(f"tremor_key {cfg.tremor_key!r} is not one of the obs keys learned from "
                             f"({', '.join(cfg.obs_keys)}): add it, name another, or set tremor_pairs to 0")
        rng = np.random.default_rng(cfg.seed)
        total = cfg.contrastive_steps * (cfg.use_s1 or cfg.use_s2) + cfg.critic_steps + 1

        def report(done: int, message: str) -> None:
            if progress:
                progress(min(done / total, 1.0), message)

        # 1. features: z-normalised with the training demos' statistics, plus position encoding
        self.normalizer = Normalizer.fit([self.spec.raw(d) for d in labeled])
        features = [self.spec.build(d, self.normalizer) for d in labeled]
        labels = [d.label for d in labeled]
        bank = SegmentBank(features, cfg.segment_length)
        self._build(bank.width)
        # 2. contrastive stage: S1 / S2 triplets shape the latent space
        sampler = TripletSampler(bank, labels, cfg, rng)
        self.history["contrastive"] = train_encoder(self.encoder, sampler, cfg, self.device, progress=report)
        done = len(self.history["contrastive"])
        # 3. the quality critic, Bradley-Terry on segment pairs from sets A > B (and clean > trembling copy)
        pool = SegmentPool(bank, labels, cfg.num_segments, rng)
        trembling = None
        if cfg.tremor_pairs > 0:
            shaky = with_tremor(labeled, cfg.tremor_key, cfg.tremor_scale, cfg.tremor_correlation,
                                np.random.default_rng([cfg.seed, 1]))  # its own stream: other draws stay put
            trembling = SegmentBank([self.spec.build(d, self.normalizer) for d in shaky], cfg.segment_length)
        self.history["critic"] = self._train_critic(bank, pool, trembling, rng, lambda n, m: report(done + n, m))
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
        report(total, "fitted the GMM")
        return self

    def _train_critic(self, bank: SegmentBank, pool: SegmentPool, trembling: SegmentBank | None,
                      rng: np.random.Generator, report) -> list[float]:
        """Bradley-Terry on pooled segment pairs from sets A > B; with `trembling` (the labelled demos with
        tremor added, frame for frame), each batch also ranks pooled segments above their trembling copies."""
        cfg = self.config
        pairs = [(a, b) for a in pool.by_label for b in pool.by_label if RANK[a] < RANK[b]]
        tremor_rows = round(cfg.tremor_pairs * cfg.batch_size) if trembling is not None else 0
        end_to_end = cfg.train_encoder_with_critic
        parameters = list(self.critic.parameters()) + (list(self.encoder.parameters()) if end_to_end else [])
        optimizer = torch.optim.Adam(parameters, lr=cfg.learning_rate)
        if not end_to_end:  # the encoder is frozen: embed the pool (and its trembling copy) once
            embedded = self._embed_all(bank, pool)
            embedded_trembling = self._embed_all(trembling, pool) if tremor_rows else None
            index_of = {label: torch.from_numpy(idx) for label, idx in pool.by_label.items()}
        losses = []
        for step in range(cfg.critic_steps):
            which = rng.integers(len(pairs), size=cfg.batch_size)
            better_rows, worse_rows = [], []
            for k, (a, b) in enumerate(pairs):
                n = int((which == k).sum())
                if n:
                    better_rows.append((a, n))
                    worse_rows.append((b, n))
            if end_to_end:
                self.encoder.train()
                better = torch.cat([self._embed_pool(bank, pool, a, n, rng) for a, n in better_rows])
                worse = torch.cat([self._embed_pool(bank, pool, b, n, rng) for b, n in worse_rows])
            else:
                better = torch.cat([embedded[index_of[a][rng.integers(len(index_of[a]), size=n)]]
                                    for a, n in better_rows])
                worse = torch.cat([embedded[index_of[b][rng.integers(len(index_of[b]), size=n)]]
                                   for b, n in worse_rows])
            self.critic.train()
            loss = bradley_terry_loss(self.critic(better), self.critic(worse), cfg.label_noise)
            if tremor_rows:
                picks = rng.integers(len(pool.demos), size=tremor_rows)
                if end_to_end:
                    demos, starts = pool.demos[picks], pool.starts[picks]
                    clean = self.encoder(torch.from_numpy(bank.cut(demos, starts)).to(self.device))
                    shaky = self.encoder(torch.from_numpy(trembling.cut(demos, starts)).to(self.device))
                else:
                    clean, shaky = embedded[picks], embedded_trembling[picks]
                loss = loss + bradley_terry_loss(self.critic(clean), self.critic(shaky), cfg.label_noise)
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            losses.append(loss.item())
            if step % 50 == 0 or step == cfg.critic_steps - 1:
                report(step + 1, f"critic step {step + 1}/{cfg.critic_steps}, loss {losses[-1]:.3f}")
        return losses

    @torch.no_grad()
    def _embed_all(self, bank: SegmentBank, pool: SegmentPool) -> torch.Tensor:
        """Embeddings of every pooled segment, cut from `bank`, in pool order (for a frozen encoder)."""
        self.encoder.eval()
        segments = bank.cut(pool.demos, pool.starts)
        return torch.cat([self.encoder(torch.from_numpy(segments[i:i + 2048]).to(self.device))
                          for i in range(0, len(segments), 2048)])

    def _embed_pool(self, bank: SegmentBank, pool: SegmentPool, label: str, n: int, rng) -> torch.Tensor:
        demos, starts = pool.draw(label, n, rng)
        return self.encoder(torch.from_numpy(bank.cut(demos, starts)).to(self.device))

    # -- scoring
    @with_cpu_threads
    def timelines(self, demos: Sequence[Demo]) -> list[SegmentScores]:
        """Per-segment critic scores and GMM labels of each demo (GMM labels empty before the GMM exists)."""
        if self.encoder is None or self.normalizer is None:
            raise RuntimeError("the model is not trained: call fit() or load() first")
        return self._timelines([d.name for d in demos], [self.spec.build(d, self.normalizer) for d in demos])

    def _timelines(self, names: Sequence[str], features: Sequence[np.ndarray]) -> list[SegmentScores]:
        return timelines(names, features, self.encoder, self.critic, self.gmm or _NoGMM(),
                         self.config.segment_length, self.config.gmm_segments_factor, self.device)

    def score(self, demos: Sequence[Demo]) -> list[DemoScore]:
        if self.gmm is None:
            raise RuntimeError("the model is not trained: call fit() or load() first")
        if not demos:
            return []
        lines = self.timelines(demos)
        if self.config.scoring == "rank_gmm":
            return rank_gmm_scores(lines, self.gmm, self.demo_gmm, self.reference_scores)
        if self.config.scoring == "fraction_good":
            return fraction_good_scores(lines, self.gmm)
        return mean_critic_scores(lines, self.gmm)

    # -- persistence
    def save(self, directory: str | Path) -> Path:
        """Write the model to a directory: weights, GMM(s), normalisation, config, feature keys and versions."""
        if self.gmm is None:
            raise RuntimeError("nothing to save: the model is not trained")
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        torch.save({"encoder": self.encoder.state_dict(), "critic": self.critic.state_dict()},
                   directory / "weights.pt")
        arrays = {"mean": self.normalizer.mean, "std": self.normalizer.std}
        arrays.update({f"gmm_{k}": v for k, v in self.gmm.to_arrays().items()})
        if self.demo_gmm is not None:
            arrays.update({f"demo_gmm_{k}": v for k, v in self.demo_gmm.to_arrays().items()})
            arrays["reference_scores"] = self.reference_scores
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
    def load_any(cls, directory: str | Path, device: str | None = None) -> L2D:
        """Load a saved L2D-family model (L2D itself or the preference baseline) by the method it records."""
        from worker.methods import savable_class

        method = cls.read_meta(directory).get("method")
        return savable_class(method).load(directory, device=device)

    @classmethod
    def load(cls, directory: str | Path, device: str | None = None) -> L2D:
        directory = Path(directory)
        meta = cls.read_meta(directory)
        if meta.get("format_version") != FORMAT_VERSION:
            raise ValueError(f"{directory}: model format {meta.get('format_version')} is not {FORMAT_VERSION}")
        # models saved before the derivative channels existed were trained without them
        config = L2DConfig.from_json({"use_velocities": False, "use_accelerations": False,
                                      "gmm_assignment": "most_probable", **meta["config"]})
        if device is not None:
            config = config.replace(device=device)
        model = cls(config)
        arrays = dict(np.load(directory / "arrays.npz"))
        model.normalizer = Normalizer(arrays["mean"], arrays["std"])
        model._build(meta["feature_width"])
        weights = torch.load(directory / "weights.pt", map_location=model.device, weights_only=True)
        model.encoder.load_state_dict(weights["encoder"])
        model.critic.load_state_dict(weights["critic"])
        model.gmm = QualityGMM.from_arrays({k[4:]: v for k, v in arrays.items() if k.startswith("gmm_")})
        if "reference_scores" in arrays:
            model.demo_gmm = QualityGMM.from_arrays(
                {k[9:]: v for k, v in arrays.items() if k.startswith("demo_gmm_")})
            model.reference_scores = arrays["reference_scores"]
        model.labels_seen = meta["labels_seen"]
        return model


class _NoGMM:
    """Stands in before the GMM is fitted: every segment unlabelled."""

    component_labels: list[str] = []

    def assign(self, values):
        return [""] * len(values)
