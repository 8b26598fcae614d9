"""Linguistic prompt (paper section V-C) with the ablation switches of Table V.

The default prompt is the paper's template verbatim, with integers in metres and headings in
degrees. Ablations: IV no coordinates in language, V no waypoint history, VI no visual component
(text only; no image is sent), VII no path history, VIII ground-truth map ("fully observed").
II and III change only the model, so their prompt is the default one.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from wayfinder_jax.base.config import STATE_MAP_SIZE_PX


@dataclass(frozen=True)
class Ablation:
    """Which parts of the multimodal query are sent (defaults: configuration I)."""

    coordinates: bool = True
    """False = IV: no coordinates in the text; the model reads the drawn, labelled axes."""
    waypoint_history: bool = True
    """False = V: previous waypoints are neither listed nor drawn."""
    visual: bool = True
    """False = VI: no state map image; the text drops its references to the image."""
    path_history: bool = True
    """False = VII: the path history is neither listed nor drawn."""
    ground_truth: bool = False
    """True = VIII: the map is the ground-truth one and the text says it is fully observed."""

    def __post_init__(self):
        if not (self.coordinates or self.visual):
            raise ValueError("an ablation without coordinates (IV) and without the image (VI) "
                             "would give the model no positions at all")

    @property
    def sends_image(self) -> bool:
        return self.visual


ABLATIONS: dict[str, Ablation] = {
    "I": Ablation(),
    "II": Ablation(),
    "III": Ablation(),
    "IV": Ablation(coordinates=False),
    "V": Ablation(waypoint_history=False),
    "VI": Ablation(visual=False),
    "VII": Ablation(path_history=False),
    "VIII": Ablation(ground_truth=True),
}
"""Table V configurations by roman numeral (II and III differ only in the model)."""


def get_ablation(ablation: Ablation | str | None) -> Ablation:
    if ablation is None:
        return Ablation()
    if isinstance(ablation, Ablation):
        return ablation
    key = str(ablation).upper()
    if key not in ABLATIONS:
        raise ValueError(f"unknown ablation {ablation!r}; choose one of {list(ABLATIONS)}")
    return ABLATIONS[key]


def metres(v: float) -> int:
    """World metres as the prompt's integer: the cell `floor(v + 0.5)`."""
    return int(math.floor(float(v) + 0.5))


def degrees(v: float) -> int:
    """A heading as an integer in [0, 360)."""
    return int(math.floor(float(v) + 0.5)) % 360


def _xy(p: Sequence[float]) -> str:
    return f"({metres(p[0])}, {metres(p[1])})"


def _xyt(p: Sequence[float]) -> str:
    theta = p[2] if len(p) > 2 else 0.0
    return f"({metres(p[0])}, {metres(p[1])}, {degrees(theta)})"


def build_prompt(*, robot: Sequence[float], target: Sequence[float],
                 start: Sequence[float] | None,
                 trajectory: Sequence[Sequence[float]] | None = (),
                 waypoints: Sequence[Sequence[float]] | None = (),
                 ablation: Ablation | str | None = None) -> str:
    """The text prompt. `robot` and the `trajectory` poses (the path history) are
    `(x, y, heading_deg)`; `target`, `start` and `waypoints` are `(x, y)`; all world metres.
    The waypoint sentence appears only when there are earlier waypoints (and ablation V is
    off); the start sentence only when `start` is given."""
    ab = get_ablation(ablation)
    trajectory = () if trajectory is None else trajectory
    waypoints = () if waypoints is None else waypoints
    vis = ab.visual
    s = [
        "You are the supervisor for a robot tasked to navigate to a target position.",
        "The robot can only see what is in front of it, but you have access to the full map "
        "and path history.",
        "The robot can navigate on its own, but it has just gotten stuck on a complex set of "
        "obstacles and is asking for your help to generate an intermediate waypoint to get "
        "unstuck and make progress towards the target.",
        "The robot can only make discrete movements forward of between 1 to 32 meters or "
        "rotate the direction it is facing by 90 degrees.",
        *_image_sentences(ab),
        *_position_sentences(ab, robot, target, start),
        *_history_sentences(ab, trajectory, waypoints),
    ]
    if vis:
        s.append("White pixels are obstacles. Black pixels are safe. Gray pixels are unknown.")
    s.append(f"Only generate a waypoint at a safe{' (black space)' if vis else ''} (x, y) "
             "coordinate, and one that has not been attempted yet.")
    s.append("Identify any complex obstacles that may block the robot from reaching the target.")
    s.append("Specifically format your response as: [STRATEGY]: reason for generating the "
             "waypoint. [WAYPOINT]: (x, y). Do not include any conversational filler.")
    return " ".join(s)


def _image_sentences(ab: Ablation) -> list[str]:
    """What the prompt says of the state map image (nothing without it, VI)."""
    if not ab.visual:
        return []
    s = ["See the given image for reference, which is an illustration of the current "
         "map and robot state."]
    if ab.ground_truth:
        s.append("The provided image was created from the ground truth occupancy grid of "
                 "the environment, thus is fully observed.")
    else:
        s.append("The provided image was created by updating an occupancy grid through ray "
                 "tracing of the robots egocentric depth sensors, IMU, and GPS, thus is only "
                 "partially observed.")
    if not ab.coordinates:
        s.append("The x and y axes of the image are labeled with tick marks in meters.")
    return s


def _position_sentences(ab: Ablation, robot: Sequence[float], target: Sequence[float],
                        start: Sequence[float] | None) -> list[str]:
    """Where the robot, the target and the start are: coordinates, or (IV) the markers."""
    vis = ab.visual
    if not ab.coordinates:
        return ["The robot is the blue square. The target is the yellow star."
                + (" The start is the green cross." if start is not None else "")]
    s = [f"The robot{' (blue square)' if vis else ''} is at {_xyt(robot)} as measured "
         "in (meters, meters, degrees).",
         f"The target{' (yellow star)' if vis else ''} is at {_xy(target)}."]
    if start is not None:
        s.append(f"The start{' (green cross)' if vis else ''} is at {_xy(start)}.")
    return s


def _history_sentences(ab: Ablation, trajectory: Sequence[Sequence[float]],
                       waypoints: Sequence[Sequence[float]]) -> list[str]:
    """The path history (unless VII) and the earlier waypoints (unless V), when there are
    any."""
    vis, coords = ab.visual, ab.coordinates
    s = []
    if ab.path_history and len(trajectory) > 0:
        drawn = " (purple lines and circles)" if vis else ""
        if coords:
            pts = ", ".join(_xyt(p) for p in trajectory)
            s.append(f"The robot has traveled with a path history{drawn} of (x, y, theta) "
                     f"coordinates: [{pts}].")
        else:
            s.append("The robot has traveled with a path history shown as purple lines and "
                     "circles.")
    if ab.waypoint_history and len(waypoints) > 0:
        drawn = " (red triangles)" if vis else ""
        if coords:
            pts = ", ".join(_xy(w) for w in waypoints)
            s.append(f"Consider the previous attempted waypoints{drawn}, which were generated "
                     "to try and unstuck the robot to no avail, are at the following (x, y) "
                     f"coordinates: [{pts}].")
        else:
            s.append("Consider the previous attempted waypoints (red triangles), which were "
                     "generated to try and unstuck the robot to no avail.")
    return s


@dataclass(frozen=True)
class Query:
    """One multimodal query: the prompt and the PNG state map (None when no image is sent)."""

    prompt: str
    image_png: bytes | None


def build_query(global_map, *, robot: Sequence[float], target: Sequence[float],
                start: Sequence[float] | None,
                trajectory: Sequence[Sequence[float]] | None = (),
                waypoints: Sequence[Sequence[float]] | None = (),
                ablation: Ablation | str | None = None, origin: tuple[int, int],
                size: int = STATE_MAP_SIZE_PX) -> Query:
    """Prompt plus state map with the ablation applied to both (trajectory / waypoints drawn only
    when listed; no image for VI). For VIII pass the ground-truth map as `global_map`."""
    from wayfinder_jax.highlevel.statemap import render_state_map

    ab = get_ablation(ablation)
    trajectory = trajectory if ab.path_history and trajectory is not None else ()
    waypoints = waypoints if ab.waypoint_history and waypoints is not None else ()
    prompt = build_prompt(robot=robot, target=target, start=start, trajectory=trajectory,
                          waypoints=waypoints, ablation=ab)
    image = None
    if ab.visual:
        image = render_state_map(global_map, robot=robot, target=target, start=start,
                                 trajectory=trajectory, waypoints=waypoints, origin=origin,
                                 size=size)
    return Query(prompt, image)


def build_query_from_context(ctx, ablation: Ablation | str | None = None,
                             size: int = STATE_MAP_SIZE_PX) -> Query:
    """`build_query` from a clients `QueryContext` (global map, origin, pose, goal, start,
    trajectory, attempted): robot = pose, target = goal, waypoints = attempted. For VIII put
    the ground-truth map in the context."""
    return build_query(ctx.global_map, robot=ctx.pose, target=ctx.goal, start=ctx.start,
                       trajectory=ctx.trajectory, waypoints=ctx.attempted, ablation=ablation,
                       origin=tuple(int(v) for v in ctx.origin), size=size)
