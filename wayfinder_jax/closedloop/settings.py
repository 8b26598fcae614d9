"""The closed loop's settings, stated once: `WayFinderConfig`.

    config = WayFinderConfig(ablation="V", max_queries=5)
    config.effective_observed, config.prompt_ablation      # derived once, when made
    statics = LoopStatics.of(config, grid)                 # the device loop's static half

`wayfinder eval` reads its flags' defaults from the fields here (`cli.eval`), the eval
options hold one (`EvalOptions.wayfinder`), a run directory's `config.json` stores it
(`to_json`: the settings, not what is derived from them), and the device loop's
`closedloop.rollout.LoopStatics` is derived from it, so each default is written in this
file and nowhere else. Importing it starts no JAX.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace

from wayfinder_jax.base.config import (
    DEFAULT_EPSILON_M,
    DEFAULT_WINDOW,
    EVAL_MULTIPLIER,
    EVAL_SLOTS,
    STATE_MAP_SIZE_PX,
)
from wayfinder_jax.highlevel.prompt import Ablation, get_ablation

OBSERVED = ("partial", "full")
RETRY = ("next-step", "reask")


@dataclass(frozen=True)
class WayFinderConfig:
    """Every knob of a closed-loop run (defaults: the paper / released values)."""

    observed: str = "partial"
    """partial: the ray-traced map M_t; full: the ground-truth map (Tables I-III)."""
    ablation: str = "I"
    """Table V configuration (prompt and image parts sent); VIII implies observed=full."""
    window: int = DEFAULT_WINDOW
    """N of eq. 4 (the window spans N + 1 distances)."""
    epsilon_m: float = DEFAULT_EPSILON_M
    """Stall threshold of eq. 5, metres."""
    max_queries: int = 10
    """Queries per episode, re-asks included; then the low level flies on alone."""
    retry: str = "next-step"
    """After a failed answer: ask again when the trigger next fires (released: the next
    step) or `reask` once at once with the reason."""
    allow_unknown: bool = False
    """Accept waypoints on unknown cells."""
    reject_repeats: bool = True
    """Reject a waypoint within 4 m of an earlier one (ours); False flies repeats again, as
    the released code, which had no validator (docs/tables.md: what ablation V measures)."""
    multiplier: float = EVAL_MULTIPLIER
    """Step limit L = ceil(multiplier x optimal)."""
    slots: int = EVAL_SLOTS
    """Episodes stepped together (the low level's evaluation uses the same number)."""
    query_batch: int = 32
    """Return to the host once this many episodes wait for an answer."""
    max_in_flight: int = 4
    """Concurrent client calls."""
    image_size: int = STATE_MAP_SIZE_PX
    """State map side in pixels (Gemma 3's input)."""
    effective_observed: str = field(init=False, repr=False, compare=False)
    """Derived: the map the high level sees (`full` when the ablation sends the ground
    truth, else `observed`)."""
    prompt_ablation: Ablation = field(init=False, repr=False, compare=False)
    """Derived: the ablation's prompt switches, its ground truth as `effective_observed`."""

    def __post_init__(self):
        if self.observed not in OBSERVED:
            raise ValueError(f"observed must be one of {OBSERVED}, got {self.observed!r}")
        if self.retry not in RETRY:
            raise ValueError(f"retry must be one of {RETRY}, got {self.retry!r}")
        get_ablation(self.ablation)
        object.__setattr__(self, "ablation", str(self.ablation).upper())
        if self.window < 1 or self.max_queries < 0 or self.slots < 1 or self.query_batch < 1:
            raise ValueError("window, slots and query_batch must be >= 1 and max_queries >= 0")
        ablation = get_ablation(self.ablation)
        observed = "full" if ablation.ground_truth else self.observed
        object.__setattr__(self, "effective_observed", observed)
        object.__setattr__(self, "prompt_ablation",
                           replace(ablation, ground_truth=observed == "full"))

    def to_json(self) -> dict:
        """The settings (not what is derived from them), as config.json stores them."""
        return {name: getattr(self, name) for name in self.field_names()}

    @classmethod
    def from_json(cls, d: dict) -> WayFinderConfig:
        return cls(**d)

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        """The settings' names (the derived fields left out)."""
        return tuple(f.name for f in fields(cls) if f.init)


DEFAULTS = WayFinderConfig()
"""The default settings (argparse reads its defaults from here)."""
