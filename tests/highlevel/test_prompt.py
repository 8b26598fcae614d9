import io
import re

import hl_scenario as scenario
import numpy as np
import pytest
from hl_support import GOLDEN, REGEN
from PIL import Image

from wayfinder_jax.highlevel.prompt import (
    ABLATIONS,
    Ablation,
    build_prompt,
    build_query,
    get_ablation,
)

# The paper's template (section V-C), verbatim, with its placeholders spelled {..}.
PAPER_TEMPLATE = (
    "You are the supervisor for a robot tasked to navigate to a target position. The robot can "
    "only see what is in front of it, but you have access to the full map and path history. The "
    "robot can navigate on its own, but it has just gotten stuck on a complex set of obstacles "
    "and is asking for your help to generate an intermediate waypoint to get unstuck and make "
    "progress towards the target. The robot can only make discrete movements forward of between "
    "1 to 32 meters or rotate the direction it is facing by 90 degrees. See the given image for "
    "reference, which is an illustration of the current map and robot state. The provided image "
    "was created by updating an occupancy grid through ray tracing of the robots egocentric "
    "depth sensors, IMU, and GPS, thus is only partially observed. The robot (blue square) is at "
    "({xr}, {yr}, {tr}) as measured in (meters, meters, degrees). The target (yellow star) is at "
    "({xt}, {yt}). The start (green cross) is at ({xo}, {yo}). The robot has traveled with a "
    "path history (purple lines and circles) of (x, y, theta) coordinates: [{path}]. Consider "
    "the previous attempted waypoints (red triangles), which were generated to try and unstuck "
    "the robot to no avail, are at the following (x, y) coordinates: [{wps}]. White pixels are "
    "obstacles. Black pixels are safe. Gray pixels are unknown. Only generate a waypoint at a "
    "safe (black space) (x, y) coordinate, and one that has not been attempted yet. Identify any "
    "complex obstacles that may block the robot from reaching the target. Specifically format "
    "your response as: [STRATEGY]: reason for generating the waypoint. [WAYPOINT]: (x, y). Do "
    "not include any conversational filler."
)


def test_default_prompt_is_the_paper_template_verbatim():
    got = build_prompt(robot=(3.4, -7.6, 450.0), target=(100, -0.5), start=(-1, 2),
                       trajectory=[(-1, 2, 0), (3.49, -7.5, 90)],
                       waypoints=[(10, 10), (-20.5, 4)])
    want = PAPER_TEMPLATE.format(xr=3, yr=-8, tr=90, xt=100, yt=0, xo=-1, yo=2,
                                 path="(-1, 2, 0), (3, -7, 90)", wps="(10, 10), (-20, 4)")
    assert got == want


def test_waypoint_sentence_only_when_there_are_waypoints():
    p = build_prompt(robot=(0, 0, 0), target=(5, 5), start=(0, 0), trajectory=[(0, 0, 0)])
    assert "previous attempted waypoints" not in p
    assert "one that has not been attempted yet" in p


@pytest.mark.parametrize("name", ["I", "IV", "V", "VI", "VII", "VIII"])
def test_golden_prompt_per_ablation(name):
    got = build_prompt(**scenario.kwargs(), ablation=name)
    path = GOLDEN / f"prompt_{name}.txt"
    if REGEN:
        path.write_text(got + "\n")
    assert got == path.read_text().rstrip("\n")


def test_ablation_contents():
    kw = scenario.kwargs()
    base = build_prompt(**kw)
    iv = build_prompt(**kw, ablation="IV")
    assert not re.search(r"\(-?\d+, -?\d+", iv)  # no coordinate pairs or triples
    assert "tick marks" in iv and "blue square" in iv
    v = build_prompt(**kw, ablation="V")
    assert "waypoints (red triangles)" not in v and "(0, 20)" not in v
    vi = build_prompt(**kw, ablation="VI")
    assert not any(w in vi for w in ("image", "pixels", "blue square", "black space"))
    assert "(18, -38, 90)" in vi and "(0, 20), (40, -80)" in vi
    vii = build_prompt(**kw, ablation="VII")
    assert "path history (" not in vii and "(-44, -40, 0)" not in vii
    viii = build_prompt(**kw, ablation="VIII")
    assert "fully observed" in viii and "partially observed" not in viii
    assert "partially observed" in base
    assert build_prompt(**kw, ablation="II") == build_prompt(**kw, ablation="III") == base


def test_ablation_lookup_and_invalid_combination():
    assert get_ablation("viii") == ABLATIONS["VIII"]
    assert get_ablation(None) == Ablation()
    with pytest.raises(ValueError, match="unknown ablation"):
        get_ablation("IX")
    with pytest.raises(ValueError, match="no positions"):
        Ablation(coordinates=False, visual=False)


def test_build_query_applies_the_ablation_to_image_and_text():
    g = scenario.scenario_map()
    q = build_query(g, origin=scenario.ORIGIN, **scenario.kwargs())
    assert q.image_png is not None and q.image_png[:8] == b"\x89PNG\r\n\x1a\n"
    assert q.prompt == build_prompt(**scenario.kwargs())
    assert build_query(g, origin=scenario.ORIGIN, **scenario.kwargs(),
                       ablation="VI").image_png is None
    no_wp = build_query(g, origin=scenario.ORIGIN, **scenario.kwargs(), ablation="V")
    from wayfinder_jax.highlevel.statemap import render_state_map
    kw = {**scenario.kwargs(), "waypoints": ()}
    decode = lambda png: np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))
    assert np.array_equal(decode(no_wp.image_png),
                          decode(render_state_map(g, origin=scenario.ORIGIN, **kw)))


def test_query_from_a_clients_query_context():
    from wayfinder_jax.highlevel.llm import QueryContext
    from wayfinder_jax.highlevel.prompt import build_query_from_context

    g = scenario.scenario_map()
    ctx = QueryContext(global_map=g, origin=(-240, -240), pose=(18.0, -38.0, 90.0),
                       goal=(120.0, 60.0), start=None,
                       trajectory=np.array([[-60.0, -40.0, 0.0], [18.0, -38.0, 90.0]]),
                       attempted=((0.0, 20.0),))
    q = build_query_from_context(ctx)
    assert "(18, -38, 90)" in q.prompt and "(120, 60)" in q.prompt and "[(0, 20)]" in q.prompt
    assert "[(-60, -40, 0), (18, -38, 90)]" in q.prompt and "green cross" not in q.prompt
    img = np.asarray(Image.open(io.BytesIO(q.image_png)).convert("RGB"))
    assert img.shape == (896, 896, 3)
    assert build_query_from_context(ctx, ablation="VI").image_png is None
