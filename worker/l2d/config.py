"""L2D's hyperparameters in one place; defaults quote the paper's appendix table where it gives one.

The paper trains for 500k steps on a GPU; on two CPU cores that would take days. The CPU budget below (500
contrastive + 1000 critic steps) was measured with `bench/l2d_budget.py` on generated Lift, unseen
demonstrators, seeds 0-2, encoder fine-tuned: budgets 250 / 500 / 1000 / 2000 critic steps reached ROC-AUC
0.880 / 0.947 / 0.961 / 0.973 (34.0 / 40.3 / 41.7 / 43.7 good demos in the top 50) in 37 / 71 / 124 / 233 s
per fit of 150 demos on one thread; 1000 keeps a fit near two minutes. Besides the budget, the derivative
channels, the synthetic tremor pairs, the ensemble, the scoring, the task cues and the
propagation over style neighbours, everything is as published.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from worker.l2d.data import DEFAULT_OBS_KEYS

# Fields read only when scoring: a fitted model may score under other values of them (config.replace).
SCORING_FIELDS = ("task_cues", "critic_gate", "propagation", "neighbours", "anchor_labels")


@dataclass(frozen=True)
class L2DConfig:
    # -- features (section 4, "Position Encoding")
    obs_keys: tuple[str, ...] = DEFAULT_OBS_KEYS
    use_actions: bool = False
    # Per-frame changes of the obs channels and their second differences. Not in the paper: on generated Lift,
    # unseen demonstrators, seed 0, they took ROC-AUC good-vs-rest from 0.66 (obs only) through 0.75
    # (+ velocities) to 0.96 (+ accelerations); see features.py for why.
    use_velocities: bool = True
    use_accelerations: bool = True
    # "per_demo" divides each demo's derivative channels by their own median frame norm (features.py): the
    # operator's overall pace and shake, which are style, are taken out. "global" is as above.
    derivative_scale: str = "global"
    position_encoding: bool = True  # use_pos_encoding: True
    # -- segments (appendix table)
    segment_length: int = 48  # discriminator_segment_length
    num_segments: int = 20000  # discriminator_num_segments: the pool training batches are drawn from
    initial_segment_length: int = 12  # initial_trajectory_segment_len: S2's initial window
    final_segment_length: int = 6  # final_trajectory_segment_len: S2's final window
    # -- encoder: LSTM -> self-attention over time with a CLS token -> MLP
    embedding_size: int = 12  # discriminator_embedding_size
    hidden_size: int = 64
    attention_heads: int = 4
    # -- contrastive stage (S1, S2, time warping)
    use_s1: bool = True
    use_s2: bool = True
    time_warp: float = 0.25  # how far the warp may move a segment's inner knot, as a share of its length
    triplet_margin: float = 1.0
    contrastive_steps: int = 500
    contrastive_learning_rate: float = 1e-3
    # -- quality critic (Bradley-Terry)
    critic_steps: int = 1000
    learning_rate: float = 1e-4  # discriminator_learning_rate
    batch_size: int = 128  # discriminator_batch_size
    label_noise: float = 0.1  # label_noise_for_Q, after T-REX
    # As published, the critic stage trains on a frozen contrastive encoder. True fine-tunes the encoder at the
    # critic's learning rate too: on the operator zoo it chose no more good demos and made a fit 2.5-4.7 times
    # slower (docs/method.md), so it is an option, not the default. The preference baseline trains end to end.
    train_encoder_with_critic: bool = False
    # Departure: synthetic tremor pairs (worker/l2d/tremor.py). Each critic batch also ranks `tremor_pairs` x
    # batch_size pooled segments above copies of themselves with an AR(1) tremor added to `tremor_key`, sized
    # `tremor_scale` times the labelled demos' own frame-to-frame acceleration. 0 gives the paper's critic.
    # bench/l2d_split.py with and without them on generated Lift and Square, unseen operators and the same
    # split swapped (`--swap`: the other style at every level), 9 runs over seeds 0-2: 45.3 good demos in the
    # top 50 against 42.0, more in 6 runs, fewer in 2; see docs/method.md for each.
    tremor_pairs: float = 0.5
    tremor_key: str = "robot0_eef_pos"
    tremor_scale: tuple[float, float] = (0.3, 1.5)
    tremor_correlation: float = 0.8
    # Departure: style augmentation (worker/l2d/restyle.py). Each labelled demo also trains as `style_copies`
    # copies of itself, each replayed at a speed drawn from `style_speed` and with a tremor drawn from
    # `style_tremor` (in units of the demos' own acceleration) added to `tremor_key`, keeping its label.
    # 0 gives the paper's training set.
    style_copies: int = 0
    style_speed: tuple[float, float] = (0.7, 1.4)
    style_tremor: tuple[float, float] = (0.0, 1.5)
    # Departure: an ensemble of `ensemble_size` encoder-critic pairs, each trained from its own seed (member 0
    # from `seed`), scoring a segment by their mean standardised critic score. bench/l2d_ensemble.py, seed 0,
    # mean good demos in the top 50 over every subset of its 4 members, one model against three: generated Lift
    # unseen 45.75 against 48.25, the same split swapped 40.75 against 43.75, familiar 44.25 against 46.5; see
    # docs/method.md for Square and the rest. On CPU, `ensemble_processes` members train at once, each in a process
    # of its own (None: as many as there are usable cores).
    ensemble_size: int = 3
    ensemble_processes: int | None = None
    # -- GMM and scoring (section 4, last two paragraphs)
    gmm_segments_factor: float = 4.0  # k in ceil(L / L1 * k)
    # Departure: "monotone" labels each segment by the GMM's boundaries between neighbouring components, so a
    # higher critic score never gets a worse label; the paper's "most_probable" component is not monotone in
    # the score and misreads unseen demonstrators (see worker/l2d/gmm.py).
    gmm_assignment: str = "monotone"
    # Departure: "mean_critic" ranks demos by their segments' mean critic score; the paper's "fraction_good"
    # (share of segments in the good component) and "rank_gmm" (figure 2: a GMM over each demo's mean and
    # variance of segment ranks) are options. See worker/l2d/scoring.py.
    scoring: str = "mean_critic"
    # Departure: task cues (worker/l2d/cues.py). Label-free, demo-level measures of how directly a demo does the
    # task (backtracking on the reach and the carry, regrasps, the object lifted and lowered, path length, long
    # stops, length, SPARC), weighted by non-negative weights fitted to the labels, join the critic's score
    # (each standardised over the demos ranked). False gives the critic's score alone.
    task_cues: bool = True
    # The critic's score (with task cues) and the label anchors (below) count fully for ranked demos of labelled
    # people and not at all for new people, whom the critic ranks by the labelled person they move like
    # (worker/l2d/evidence.py).
    critic_gate: bool = True
    # Departure: propagation over style neighbours (worker/l2d/propagation.py). Each ranked demo's score is
    # pulled towards those of the `neighbours` demos ranked with it that are closest in style (style.py);
    # `propagation` is how far scores spread (0 gives each demo its own score, as published). `anchor_labels`
    # adds the labelled demos to the graph, held at their labels, as far as the ranked demos are labelled
    # people's (worker/l2d/evidence.py).
    propagation: float = 0.97
    neighbours: int = 5
    anchor_labels: bool = True
    min_demos_per_level: int = 2
    # -- reproducibility
    seed: int = 0
    device: str = "auto"  # "auto", "cpu", "cuda"
    cpu_threads: int | None = 1  # torch intra-op threads while fitting/scoring; None leaves torch's setting

    def replace(self, **changes) -> L2DConfig:
        return dataclasses.replace(self, **changes)

    def to_json(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_json(cls, data: dict) -> L2DConfig:
        known = {f.name for f in dataclasses.fields(cls)}
        values = {k: v for k, v in data.items() if k in known}
        for name in ("obs_keys", "tremor_scale", "style_speed", "style_tremor"):  # JSON lists, config tuples
            if name in values:
                values[name] = tuple(values[name])
        return cls(**values)


