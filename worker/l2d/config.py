"""L2D's hyperparameters in one place; defaults quote the paper's appendix table where it gives one.

The paper trains for 500k steps on a GPU; the CPU budget below (250 contrastive + 1000 critic steps) keeps a
fit of 150 demos near a minute on one thread. Each departure from the paper has a one-line comment here;
why it is on or off, and the figures that decided it, are in docs/method.md.

The config checks itself: every value's type (where a JSON client could send the wrong one), its range or
choices (LIMITS, a table other layers read: the service's 422s and its form's limits come from it) and the rules
between fields; a bad one is a ConfigError naming the field. A saved model's config is read back with
`from_saved`, as it was trained.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import numbers
import typing
from dataclasses import dataclass
from typing import Any

from worker.l2d.data import CUE_NAMES, DEFAULT_OBS_KEYS

# The encoder's arithmetic (encoder.py); here, so reading a config never imports torch.
PRECISIONS = ("float32", "bfloat16")

# Fields read only when scoring: a fitted model may score under other values of them (config.replace).
SCORING_FIELDS = ("task_cues", "cue_view", "cue_significance", "ignored_cues", "critic_gate", "propagation",
                  "propagation_steps", "neighbours", "anchor_labels")


class ConfigError(ValueError):
    """A value L2DConfig refuses; `field` names the field, the message the field and the rule it breaks."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(message)
        self.field = field


@dataclass(frozen=True)
class Limits:
    """The range or the choices of one field, in JSON Schema's words. Numbers: `minimum` and `maximum` are
    inclusive, `exclusive_minimum` is not. For a pair (low, high), they bound both and low <= high."""

    minimum: float | None = None
    exclusive_minimum: float | None = None
    maximum: float | None = None
    choices: tuple[str, ...] | None = None


# Every int must be >= 0 (numpy refuses negative seeds), counts and sizes >= 1. The upper bounds keep any value
# from sizing an allocation or a loop beyond reason or overflowing a seed (scikit-learn's GMM takes a
# random_state of at most 2**32 - 1); they are far above the defaults and the paper's 500k steps. Every int
# field has one (tests/security/test_integer_bounds.py checks that).
LIMITS: dict[str, Limits] = {
    "derivative_scale": Limits(choices=("global", "per_demo")),
    "cue_view": Limits(choices=("level", "spread", "shortfall", "both", "events", "validated", "blend")),
    "cue_significance": Limits(exclusive_minimum=0.0, maximum=1.0),
    "ignored_cues": Limits(choices=CUE_NAMES),
    "segment_length": Limits(2, maximum=10_000),  # a segment bank cuts segments of 2 frames or more
    "num_segments": Limits(1, maximum=10_000_000),
    "initial_segment_length": Limits(1, maximum=10_000),
    "final_segment_length": Limits(1, maximum=10_000),
    "embedding_size": Limits(1, maximum=4096),
    "hidden_size": Limits(1, maximum=4096),
    "attention_heads": Limits(1, maximum=256),
    "time_warp": Limits(0.0, maximum=1.0),
    "triplet_margin": Limits(0.0),
    "contrastive_steps": Limits(0, maximum=100_000_000),
    "contrastive_learning_rate": Limits(exclusive_minimum=0.0),
    "critic_steps": Limits(1, maximum=100_000_000),
    "learning_rate": Limits(exclusive_minimum=0.0),
    "batch_size": Limits(1, maximum=65_536),
    "label_noise": Limits(0.0, maximum=0.5),
    "tremor_pairs": Limits(0.0, maximum=100.0),  # tremor rows per critic batch, times batch_size
    "tremor_scale": Limits(exclusive_minimum=0.0),
    "tremor_correlation": Limits(0.0, maximum=0.99),
    "style_copies": Limits(0, maximum=64),
    "style_speed": Limits(0.1, maximum=10.0),  # a copy's length is T / speed
    "style_tremor": Limits(0.0, maximum=100.0),
    "ensemble_size": Limits(1, maximum=100),
    "ensemble_processes": Limits(1, maximum=1024),
    "gmm_segments_factor": Limits(exclusive_minimum=0.0, maximum=1000.0),  # GMM components, times demo length
    "gmm_assignment": Limits(choices=("monotone", "most_probable")),
    "scoring": Limits(choices=("mean_critic", "fraction_good", "rank_gmm")),
    "propagation": Limits(0.0, maximum=0.999),
    "propagation_steps": Limits(0, maximum=10_000),
    "neighbours": Limits(1, maximum=1000),
    "min_demos_per_level": Limits(1, maximum=1_000_000),
    "seed": Limits(0, maximum=2**32 - 1),
    "device": Limits(choices=("auto", "cpu", "cuda")),
    "precision": Limits(choices=PRECISIONS),
    "cpu_threads": Limits(1, maximum=1024),
}


@dataclass(frozen=True)
class L2DConfig:
    # -- features (section 4, "Position Encoding")
    obs_keys: tuple[str, ...] = DEFAULT_OBS_KEYS
    use_actions: bool = False
    # Departure: per-frame changes of the obs channels and their second differences (features.py).
    use_velocities: bool = True
    use_accelerations: bool = True
    # Under trial: "per_demo" divides each demo's derivative channels by their own median frame norm.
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
    # 250: the same good demos as 500 on every zoo world measured (8 Lift, 1 Square, both splits), in half the fit
    contrastive_steps: int = 250
    contrastive_learning_rate: float = 1e-3
    # -- quality critic (Bradley-Terry)
    critic_steps: int = 1000
    learning_rate: float = 1e-4  # discriminator_learning_rate
    batch_size: int = 128  # discriminator_batch_size
    label_noise: float = 0.1  # label_noise_for_Q, after T-REX
    # As published, the critic trains on the frozen contrastive encoder; True fine-tunes it too (slower, no better).
    train_encoder_with_critic: bool = False
    # Under trial: synthetic tremor pairs (tremor.py), segments ranked above copies with a tremor; 0 = the paper's.
    tremor_pairs: float = 0.0
    tremor_key: str = "robot0_eef_pos"
    tremor_scale: tuple[float, float] = (0.3, 1.5)
    tremor_correlation: float = 0.8
    # Under trial: style augmentation (restyle.py), labelled demos replayed at other speeds and tremors.
    style_copies: int = 0
    style_speed: tuple[float, float] = (0.7, 1.4)
    style_tremor: tuple[float, float] = (0.0, 1.5)
    # Departure: an ensemble of encoder-critic pairs from their own seeds (ensemble.py); processes None = all at
    # once up to two per core (ensemble.processes_for).
    ensemble_size: int = 3
    ensemble_processes: int | None = None
    # -- GMM and scoring (section 4, last two paragraphs)
    gmm_segments_factor: float = 4.0  # k in ceil(L / L1 * k)
    # Departure: "monotone" segment labels from the GMM's boundaries (gmm.py); the paper's is "most_probable".
    gmm_assignment: str = "monotone"
    # Departure: demos ranked by mean critic score (scoring.py); the paper's "fraction_good" and "rank_gmm" too.
    scoring: str = "mean_critic"
    # Departure: label-weighted task cues (cues.py: backtracking, regrasps, stops ...) join the critic's score.
    task_cues: bool = True
    # Departure: event counts as measured, the other cues against the same person's better demos
    # (evidence.CUE_VIEWS; "shortfall": every cue against them, the default until 2026-12-23; "level": as measured).
    cue_view: str = "events"
    # Cue weights count only if shuffled labels fit as well at most this often (cues.py); 1 = always, the default
    # since 2026-12-24 (0.05 until then): on the zoo the check never helped and once dropped the right cues.
    cue_significance: float = 1.0
    # Task cues (cues.CUES) the score leaves out, whatever the labels say: "height_swings", which counts lifts and
    # lowerings at any height and so also a trembling hand's slow wander while it carries the object; "relifts"
    # counts them near the surface the object rests on. The default since 2026-12-24 (("relifts",) until then):
    # on the zoo's unseen Square split 85.6% of the top K good, worst world 40%, against 83.8% and 0%, the same
    # on every other split. "stalls" (mid-task pauses read by progress, not speed) counts since that day too:
    # unseen Square 95.0% (worst 75%) against 85.6% (40%), Lift 97.5% (90%) against 98.1% (95%) (bench/zoo.py).
    ignored_cues: tuple[str, ...] = ("height_swings",)
    # Departure: the critic (with task cues) and label anchors count only for people like the labelled (evidence.py).
    critic_gate: bool = True
    # Departure: scores spread over style neighbours (propagation.py; 0 = each alone), labelled demos as anchors.
    propagation: float = 0.97
    # 0: scores spread to the fixed point at `propagation` (the default until 2026-12-24); N: N steps of each demo
    # taking its neighbours' mean (propagation.py says why). 8 since 2026-12-24: on 16 zoo worlds a task, unseen,
    # Lift 97.5% of the top K good (worst world 80%) against 89.7% (10%), Square 87.2% (15%) against 84.1% (0%),
    # familiar within a demo (bench/zoo.py; chosen between 8 and 16 on worlds 0-11 and Lift's 12-15).
    propagation_steps: int = 8
    neighbours: int = 5
    anchor_labels: bool = True
    min_demos_per_level: int = 2
    # -- reproducibility
    seed: int = 0
    device: str = "auto"  # "auto", "cpu", "cuda"
    # Under trial: "bfloat16" runs the encoder under bfloat16 autocast (encoder.py), about twice as fast where the
    # hardware has bfloat16 units (AMX, AVX512-BF16, CUDA) and slower where it is emulated.
    precision: str = "float32"
    cpu_threads: int | None = 1  # torch intra-op threads while fitting/scoring; None leaves torch's setting

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            object.__setattr__(self, f.name, check_field(f.name, getattr(self, f.name)))
        check_fields_together(self)

    def replace(self, **changes: Any) -> L2DConfig:
        if not self.__dict__.get("_saved"):
            return dataclasses.replace(self, **changes)
        # a saved model's config: the fields changed are checked, the others stay as trained
        checked = {name: check_field(name, value) for name, value in changes.items()}
        return L2DConfig.from_saved({**{f.name: getattr(self, f.name) for f in dataclasses.fields(self)}, **checked})

    def to_json(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_json(cls, data: dict) -> L2DConfig:
        """A config from JSON (lists for tuples), checked; names that are not fields are ignored."""
        known = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: v for k, v in data.items() if k in known})

    @classmethod
    def from_saved(cls, data: dict) -> L2DConfig:
        """The config a saved model was trained with, not checked: it was good enough to train that model, and
        a rule added or tightened since must not lock the model out. `replace` checks the fields it changes."""
        config = object.__new__(cls)
        for f in dataclasses.fields(cls):
            value = data.get(f.name, f.default if f.default is not dataclasses.MISSING else dataclasses.MISSING)
            if value is dataclasses.MISSING:
                value = f.default_factory()  # type: ignore[misc]
            object.__setattr__(config, f.name, tuple(value) if isinstance(value, list) else value)
        object.__setattr__(config, "_saved", True)
        return config


_NAMES = {int: "an integer", float: "a number", bool: "true or false", str: "a string"}


@functools.cache
def _types() -> dict[str, Any]:
    hints = typing.get_type_hints(L2DConfig)
    return {f.name: hints[f.name] for f in dataclasses.fields(L2DConfig)}


def _describe(hint: Any) -> str:
    """A type as a JSON client thinks of it."""
    if hint in _NAMES:
        return _NAMES[hint]
    args = typing.get_args(hint)
    if typing.get_origin(hint) is tuple:
        return "a list of strings" if args[-1] is Ellipsis else "a list of two numbers"
    return " or ".join(_NAMES[a] for a in args if a is not type(None)) + " or null"


def _number(name: str, value: Any, kind: type, shown: Any) -> float:
    """`value` as an int or a float (`kind`) field holds it (an int is a number too; true and false are neither),
    else a ConfigError naming the field's type and showing `shown`, the value as given."""
    if not isinstance(value, bool):
        if kind is int and isinstance(value, numbers.Integral):  # numpy's ints too
            return int(value)
        if kind is float and isinstance(value, numbers.Real):
            try:
                return float(value)
            except OverflowError:
                raise ConfigError(name, f"{name}: must be a finite number, got {shown!r}") from None
    raise ConfigError(name, f"{name}: expected {_describe(_types()[name])}, got {shown!r}")


def _range_problem(value: float, limits: Limits) -> str | None:
    if isinstance(value, float) and not math.isfinite(value):
        return "must be a finite number"
    low, high = limits.minimum, limits.maximum
    if limits.exclusive_minimum is not None and value <= limits.exclusive_minimum:
        return f"must be greater than {limits.exclusive_minimum:g}"
    if isinstance(value, float) and low is not None and high is not None:
        return None if low <= value <= high else f"must be between {low:g} and {high:g}"
    if low is not None and value < low:
        return "must not be negative" if low == 0 else f"must be at least {low:g}"
    if high is not None and value > high:
        return f"must be at most {high:g}" if isinstance(high, float) else f"must be at most {high}"
    return None


def _pair_rule(limits: Limits) -> str:
    left = (f"{limits.minimum:g} <= " if limits.minimum is not None
            else f"{limits.exclusive_minimum:g} < " if limits.exclusive_minimum is not None else "")
    right = f" <= {limits.maximum:g}" if limits.maximum is not None else ""
    return f"must be two numbers, low and high, with {left}low <= high{right}"


def check_field(name: str, value: Any) -> Any:
    """`value` as field `name` holds it (a list as a tuple, an int as a float where a number is wanted), or a
    ConfigError saying which rule it breaks. The rules between fields are `check_fields_together`'s."""
    types = _types()
    if name not in types:
        raise ConfigError(name, f"{name}: not a field of L2DConfig")
    hint, limits = types[name], LIMITS.get(name, Limits())
    args = typing.get_args(hint)
    if hint is bool or hint is str:
        if not isinstance(value, hint):
            raise ConfigError(name, f"{name}: expected {_describe(hint)}, got {value!r}")
        if limits.choices is not None and value not in limits.choices:
            raise ConfigError(name, f"{name}: must be one of {', '.join(map(repr, limits.choices))}, got {value!r}")
        return value
    if typing.get_origin(hint) is tuple:
        if not isinstance(value, list | tuple):
            raise ConfigError(name, f"{name}: expected {_describe(hint)}, got {value!r}")
        if args[-1] is Ellipsis:  # obs_keys, ignored_cues
            if not all(isinstance(v, str) for v in value):
                raise ConfigError(name, f"{name}: expected {_describe(hint)}, got {value!r}")
            if limits.choices is not None:  # any of the choices, each once, none at all too
                strays = [v for v in value if v not in limits.choices]
                if strays or len(set(value)) != len(value):
                    raise ConfigError(name, f"{name}: each at most once, of {', '.join(map(repr, limits.choices))}; "
                                            f"got {value!r}")
                return tuple(c for c in limits.choices if c in value)  # in the choices' order: one config, one form
            if not value:
                raise ConfigError(name, f"{name}: must name at least one observation key, got {value!r}")
            return tuple(value)
        if len(value) != 2:
            raise ConfigError(name, f"{name}: expected {_describe(hint)}, got {value!r}")
        low, high = (_number(name, v, float, value) for v in value)
        if _range_problem(low, limits) or _range_problem(high, limits) or low > high:
            raise ConfigError(name, f"{name}: {_pair_rule(limits)}, got {value!r}")
        return (low, high)
    if value is None and type(None) in args:
        return None
    number = _number(name, value, next((a for a in args if a is not type(None)), hint), value)
    problem = _range_problem(number, limits)
    if problem:
        raise ConfigError(name, f"{name}: {problem}, got {value!r}")
    return number


def check_fields_together(config: L2DConfig) -> None:
    """The rules between fields, a ConfigError naming the first field of a broken one."""
    if config.tremor_pairs > 0 and config.tremor_key not in config.obs_keys:
        raise ConfigError("tremor_key", f"tremor_key {config.tremor_key!r} must be one of obs_keys "
                                        f"({', '.join(config.obs_keys)}) while tremor_pairs is above 0; add it, "
                                        "name another, or set tremor_pairs to 0")
    if config.hidden_size % config.attention_heads:
        raise ConfigError("hidden_size", f"hidden_size ({config.hidden_size}) must be a multiple of "
                                         f"attention_heads ({config.attention_heads})")


def limits_json() -> dict[str, dict[str, Any]]:
    """Every field's type and limits as JSON, for a client (a form) to offer and check values the same way:
    {"type": "integer" | "number" | "boolean" | "string" | "array", "nullable", "items" (an array's: "string" or
    "number"), "min_items", "max_items", "ordered" (a pair: low <= high), and Limits' fields where set}."""
    out: dict[str, dict[str, Any]] = {}
    for name, hint in _types().items():
        args = typing.get_args(hint)
        nullable = type(None) in args
        base = next((a for a in args if a is not type(None)), hint) if nullable else hint
        if typing.get_origin(base) is tuple:
            strings = {"type": "array", "items": "string", "min_items": 0 if LIMITS.get(name, Limits()).choices else 1}
            entry: dict[str, Any] = (strings if args[-1] is Ellipsis
                                     else {"type": "array", "items": "number", "min_items": 2, "max_items": 2,
                                           "ordered": True})
        else:
            entry = {"type": {int: "integer", float: "number", bool: "boolean", str: "string"}[base]}
        if nullable:
            entry["nullable"] = True
        limits = LIMITS.get(name, Limits())
        entry.update({k: list(v) if isinstance(v, tuple) else v
                      for k, v in dataclasses.asdict(limits).items() if v is not None})
        out[name] = entry
    return out


