"""Training on several layouts (issue 29): one env over stacked grids, a mini-sized case."""

import dataclasses

import jax
import numpy as np
import pytest

from wayfinder_jax.agent.curriculum import Curriculum, sample_episodes
from wayfinder_jax.agent.train_config import TrainConfig
from wayfinder_jax.envs.env import device_array
from wayfinder_jax.envs.layouts import aligned_stack, layout_bytes, merge_pathsets, stack_layouts
from wayfinder_jax.experiments.runner import TrainingRun
from wayfinder_jax.experiments.training import family_layouts
from wayfinder_jax.paths.generate import make_paths
from wayfinder_jax.world.grid import load_grid
from wayfinder_jax.world.maps import Map, load_map, save_map


def leaves_equal(a, b) -> bool:
    return all(np.array_equal(x, y) for x, y in zip(jax.tree_util.tree_leaves(a),
                                                    jax.tree_util.tree_leaves(b), strict=True))


@pytest.fixture(scope="module")
def mirrored_minis(tmp_path_factory):
    """Two more mini-sized layouts: `mini` mirrored east-west (a training layout) and
    north-south (a validation layout); their free cells and paths differ from mini's."""
    folder = tmp_path_factory.mktemp("layouts")
    mini = load_map("mini")
    files = []
    for name, flip in (("mini-ew", np.s_[::-1, :]), ("mini-ns", np.s_[:, ::-1])):
        m = Map(name, mini.lo[flip].copy(), mini.hi[flip].copy(), mini.terrain[flip].copy(),
                mini.origin)
        save_map(m, folder / f"{name}.npz")
        files.append(str(folder / f"{name}.npz"))
    return files


@pytest.fixture(scope="module")
def two_layouts(small_config, mirrored_minis):
    return dataclasses.replace(small_config, layouts=(mirrored_minis[0],),
                               val_layouts=(mirrored_minis[1],))


@pytest.fixture(scope="module")
def layout_run(two_layouts, mini_grid):
    return TrainingRun(two_layouts, grid=mini_grid)


def test_stacking_offsets_states_and_merges_the_path_sets(mini_grid, mirrored_minis):
    other = load_grid(mirrored_minis[0], "cpu", show_progress=False)
    sets = [make_paths(g.map_name if g is mini_grid else mirrored_minis[0], "all", 4,
                       levels=range(2, 6), show_progress=False).to_pathset(g)
            for g in (mini_grid, other)]
    stack = stack_layouts([mini_grid, other], sets)
    n = mini_grid.num_states
    assert stack.offsets.tolist() == [0, n, n + other.num_states]
    params = stack.params
    np.testing.assert_array_equal(np.asarray(params.depth[n:]), other.depth)
    np.testing.assert_array_equal(np.asarray(params.next_state[:n]), mini_grid.next_state)
    np.testing.assert_array_equal(np.asarray(params.next_state[n:]), other.next_state + n)
    np.testing.assert_array_equal(np.asarray(params.state_xy[n:]), other.state_xy())
    assert other.depth.shape[0] and not np.array_equal(other.depth, mini_grid.depth[
        :other.depth.shape[0]])
    # the merged set: every path of each set once, shifted, and sorted by level
    merged = params.paths
    optimal, start = np.asarray(merged.optimal), np.asarray(merged.start)
    assert len(optimal) == sets[0].size + sets[1].size and (np.diff(optimal) >= 0).all()
    offsets = np.asarray(merged.level_offsets)
    for lv in range(2, 6):
        assert (optimal[offsets[lv]:offsets[lv + 1]] == lv).all()
    layout = stack.layout_of(start)
    for k, s in enumerate(sets):
        got = sorted(zip((start[layout == k] - stack.offsets[k]).tolist(),
                         np.asarray(merged.goal)[layout == k].tolist(), strict=True))
        want = sorted(zip(np.asarray(s.start).tolist(), np.asarray(s.goal).tolist(),
                          strict=True))
        assert got == want
    assert layout_bytes(mini_grid) == (mini_grid.depth.nbytes + n * (20 * 4 + 2 * 4 + 4))


def test_the_stack_holds_every_state_and_wants_a_path_set_per_grid(mini_grid, mirrored_minis):
    other = load_grid(mirrored_minis[0], "cpu", show_progress=False)
    paths = make_paths("mini", "all", 2, levels=range(2, 4), show_progress=False)
    stack = stack_layouts([mini_grid, other], [paths.to_pathset(mini_grid)] * 2)
    assert stack.params.depth.shape[0] == mini_grid.num_states + other.num_states
    with pytest.raises(ValueError, match="one path set per grid"):
        stack_layouts([mini_grid, other], [paths.to_pathset(mini_grid)])


def test_the_stacked_depth_is_handed_to_the_device_without_a_copy(capsys):
    """`np.concatenate`'s result starts 16 bytes past a 64-byte boundary, which the CPU
    backend copies (8 whole layouts twice over 24 GB, issue 38's C5); the aligned stack is
    the same values, read-only, and aliased."""
    parts = [np.arange(k * 6, dtype=np.uint8).reshape(k, 2, 3) for k in (3, 1, 4)]
    stacked = aligned_stack(parts)
    np.testing.assert_array_equal(stacked, np.concatenate(parts))
    assert stacked.dtype == np.uint8 and not stacked.flags.writeable
    assert stacked.ctypes.data % 64 == 0
    assert device_array(stacked).unsafe_buffer_pointer() == stacked.ctypes.data
    assert capsys.readouterr().err == ""  # quiet unless asked
    blocks = [np.zeros((5, 1024, 1024), np.uint8), np.ones((64 + 3, 1024, 1024), np.uint8)]
    stacked = aligned_stack(blocks, show_progress=True)  # 72 MiB: two 64 MiB steps and a few
    assert stacked.shape == (72, 1024, 1024) and stacked[:5].max() == 0 and stacked[5:].min() == 1
    bar = capsys.readouterr().err.split("\r")[-1]
    assert bar.startswith("stack layouts [") and " 72/72 MiB " in bar and bar.endswith("\n")


def test_merge_keeps_each_level_of_every_layout():
    from wayfinder_jax.paths.pathset import PathSet, level_offsets

    def pathset(start, optimal):
        optimal = np.asarray(optimal, np.int32)
        return PathSet(np.asarray(start, np.int32), np.zeros((len(start), 2), np.float32),
                       optimal, level_offsets(optimal))

    merged = merge_pathsets([pathset([5, 6, 7], [2, 2, 3]), pathset([1, 2], [3, 4])], [0, 100])
    assert np.asarray(merged.start).tolist() == [5, 6, 7, 101, 102]
    assert np.asarray(merged.optimal).tolist() == [2, 2, 3, 3, 4]
    assert np.asarray(merged.level_offsets).tolist() == [0, 0, 0, 2, 4, 5]


def test_every_level_draws_from_both_layouts(layout_run):
    stack, c = layout_run.layouts, layout_run.config
    curriculum = dataclasses.replace(Curriculum(**c.curriculum_kwargs()), lower_prob=0.0)
    for level in range(c.min_level, 7):
        start, _, _, optimal = sample_episodes(jax.random.split(jax.random.key(level), 400),
                                               layout_run.env_params.paths, level, curriculum,
                                               c.step_multiplier)
        assert (np.asarray(optimal) == level).all()
        drawn = np.bincount(stack.layout_of(np.asarray(start)), minlength=2)
        assert drawn.min() > 100, (level, drawn)  # about half each


@pytest.mark.slow  # trains and resumes on the stacked layouts: a training chunk of its own
def test_states_never_cross_layouts_and_a_resume_is_bit_identical(layout_run, tmp_path):
    whole = layout_run([0], show_progress=False)[0]
    stack, state = layout_run.layouts, whole.state
    states = np.asarray(state.buffer.data.states)[: int(state.buffer.size)]
    layout = np.where(states >= 0, stack.layout_of(np.maximum(states, 0)), -1)
    first = layout[:, 0]
    assert set(first.tolist()) == {0, 1}  # both layouts were flown
    assert ((layout == first[:, None]) | (layout == -1)).all()  # one layout per transition
    env_layout = stack.layout_of(np.asarray(state.env_state.history).clip(0))
    assert (env_layout == env_layout[:, :1]).all()

    run_dir = tmp_path / "run"
    part = layout_run([0], run_dirs=[run_dir], max_chunks=1, show_progress=False)[0]
    assert part.stopped == "max_chunks"
    resumed = layout_run.resume([run_dir], show_progress=False)[0]
    assert int(resumed.state.env_steps) == int(state.env_steps)
    assert leaves_equal(resumed.state, state)
    assert leaves_equal(resumed.best_params, whole.best_params)


@pytest.mark.slow  # validates on the stacked layouts: a compiled flight of its own
def test_validation_pools_the_held_out_layout(layout_run, two_layouts):
    params = layout_run.init(0).learner.params
    val = layout_run.validate(params)
    names = list(val["per_layout"])
    assert names == ["mini", two_layouts.val_layouts[0]]
    sizes = [len(val.optimal) for val in layout_run._val]
    pooled = np.dot([val["per_layout"][n] for n in names], sizes) / sum(sizes)
    assert val["accuracy"] == pytest.approx(pooled)


def test_a_layouts_run_chooses_on_its_maps_selection_set(two_layouts, mini_grid, tmp_path,
                                                         monkeypatch):
    """issue 38's C5: with layouts, `selection_split` is `map`'s committed set, flown on the
    map's own states (the stack's first layout, offset 0) with the stack's tables; a run with
    a region still refuses one."""
    import wayfinder_jax.paths.committed as committed

    far = make_paths("mini", "val_cross", 2, levels=range(2, 7), seed=1, per_goal_level=1,
                     max_per_goal=1, show_progress=False)
    monkeypatch.setattr(committed, "PATHS_DIR", tmp_path)
    far.save(tmp_path / "mini-val-far.npz")
    run = TrainingRun(dataclasses.replace(two_layouts, selection_split="val-far"),
                      grid=mini_grid)
    [chosen] = run._selection
    alone = far.to_pathset(mini_grid)
    assert chosen.params is run.layouts.params and len(chosen.optimal) == len(far) == 10
    np.testing.assert_array_equal(np.asarray(chosen.start), alone.start)
    np.testing.assert_array_equal(np.asarray(chosen.goal), alone.goal)
    assert int(np.asarray(chosen.start).max()) < run.layouts.offsets[1] == mini_grid.num_states
    with pytest.raises(ValueError, match="a run with a region chooses on `val`"):
        TrainingRun(dataclasses.replace(two_layouts, layouts=(), val_layouts=(),
                                        region=(-10, -10, 10, 10), selection_split="val-far"))


def test_a_one_layout_run_is_unchanged(small_run, layout_run):
    """Without layouts the run keeps one validation set and no stack (the NH-only row)."""
    assert small_run.layouts is None and len(small_run._val) == 1
    assert small_run.validate(small_run.init(0).learner.params).keys() == {"accuracy",
                                                                            "per_level"}
    assert layout_run.env_params.depth.shape[0] > small_run.env_params.depth.shape[0]


@pytest.mark.parametrize("change, match", [
    ({"layouts": ("neighborhood-s24",)}, "neighborhood-s24 is a reporting layout"),
    ({"val_layouts": ("neighborhood-s24",)}, "neighborhood-s24 is a reporting layout"),
    ({"layouts": ("blocks",)}, r"\['blocks'\]: a layout is used whole"),
    ({"val_layouts": ("neighborhood",)}, r"\['neighborhood'\]: a layout is used whole"),
])
def test_layouts_that_only_report_are_refused(small_config, change, match):
    config = dataclasses.replace(small_config, **change)
    with pytest.raises(ValueError, match=match):
        TrainingRun(config)


def test_layout_fields_are_checked(small_config):
    with pytest.raises(ValueError, match="distinct maps"):
        dataclasses.replace(small_config, layouts=("mini",))
    with pytest.raises(ValueError, match="cannot be combined with a region"):
        dataclasses.replace(small_config, layouts=("a.npz",), region=(0, 0, 5, 5))
    with pytest.raises(ValueError, match="layouts' must be a list of map names"):
        TrainConfig.from_json({"layouts": "neighborhood-s101"})
    assert TrainConfig.from_json({"layouts": ["a.npz"]}).layouts == ("a.npz",)
    assert TrainConfig.from_json({}).layouts == ()  # configs from before issue 29 load


def test_the_layouts_option_takes_the_manifest_family():
    assert family_layouts("neighborhood", None) == family_layouts("neighborhood", 1) == {}
    assert family_layouts("neighborhood", 4) == {
        "layouts": ["neighborhood-s101", "neighborhood-s102", "neighborhood-s103"],
        "val_layouts": ["neighborhood-s104"]}
    assert family_layouts("neighborhood", 2)["layouts"] == ["neighborhood-s101"]
    assert family_layouts("neighborhood", 8)["layouts"] == [  # issue 38's C5
        f"neighborhood-s{s}" for s in (101, 102, 103, 105, 106, 107, 108)]
    with pytest.raises(ValueError, match="7 training layouts .* at most --layouts 8"):
        family_layouts("neighborhood", 9)
    with pytest.raises(ValueError, match="'mini' has 0 training layouts"):
        family_layouts("mini", 2)


def test_the_cli_resolves_layouts_before_any_work(capsys, tmp_path):
    """`wayfinder train --layouts K` reaches TrainConfig through the family; a map without
    one is one line, before any cache is built."""
    from wayfinder_jax.cli import main

    assert main(["train", "--map", "mini", "--layouts", "2", "--out", str(tmp_path / "r")]) == 2
    assert "'mini' has 0 training layouts" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()
    assert main(["train", "--map", "neighborhood", "--layouts", "2", "--region", "0", "0", "9",
                 "9", "--out", str(tmp_path / "r")]) == 2
    assert "cannot be combined with a region" in capsys.readouterr().err


def test_the_layouts_policy_ships_beside_the_shipped_one():
    """issue 29: the validation-best layouts seed ships as `--policy layouts`; the NH-only
    policy stays the default (the paper's protocol row)."""
    from pathlib import Path

    from wayfinder_jax.agent.policy import (
        DEFAULT_POLICY,
        LAYOUTS_POLICY,
        load_policy,
        policy_file,
    )

    root = Path(__file__).resolve().parents[2]
    assert LAYOUTS_POLICY.read_bytes() == (
        root / "docs/training/issue29/seed1/policy.msgpack").read_bytes()
    config = load_policy(LAYOUTS_POLICY).config
    assert config["layouts"] == ["neighborhood-s101", "neighborhood-s102", "neighborhood-s103"]
    assert config["val_layouts"] == ["neighborhood-s104"]
    assert "layouts" not in load_policy().config or load_policy().config["layouts"] == []
    assert policy_file("layouts") == str(LAYOUTS_POLICY)
    assert policy_file("shipped") == str(DEFAULT_POLICY)
    assert policy_file("runs/x/policy.msgpack") == "runs/x/policy.msgpack"


def test_eval_takes_the_layouts_policy_by_name():
    from wayfinder_jax.agent.policy import LAYOUTS_POLICY
    from wayfinder_jax.cli import build_parser
    from wayfinder_jax.experiments.eval_options import EvalOptions

    args = build_parser().parse_args(["eval", "--map", "neighborhood", "--split", "test",
                                      "--high-level", "none", "--policy", "layouts", "shipped"])
    options = EvalOptions.from_args(args)
    assert options.policies[0] == str(LAYOUTS_POLICY) and options.policies[1].endswith(
        "data/policy.msgpack")


def reference_file(name: str, copy_to=None) -> str:
    """The path of a reference map's file, or of a copy of it at `copy_to`."""
    import shutil

    from wayfinder_jax.world.maps import REFERENCE_DIR

    source = REFERENCE_DIR / f"{name}.npz"
    return str(shutil.copyfile(source, copy_to) if copy_to else source)


@pytest.mark.parametrize("change, match", [
    (lambda tmp: {"layouts": (reference_file("neighborhood"),)},
     r"neighborhood.npz \(the reference map 'neighborhood',.*: a layout is used whole"),
    (lambda tmp: {"layouts": (reference_file("neighborhood-s24", tmp / "mine.npz"),)},
     r"mine.npz \(the reference map 'neighborhood-s24',.*\) is a reporting layout"),
    (lambda tmp: {"map": reference_file("neighborhood-s24")},
     r"neighborhood-s24.npz \(the reference map 'neighborhood-s24',.*\) is a reporting"),
    (lambda tmp: {"val_layouts": (reference_file("blocks", tmp / "b.npz"),)},
     r"b.npz \(the reference map 'blocks',.*: a layout is used whole"),
    (lambda tmp: {"layouts": ("neighborhood-s101",),
                  "val_layouts": (reference_file("neighborhood-s101", tmp / "v.npz"),)},
     r"v.npz holds the same map as neighborhood-s101"),
])
def test_the_layout_guards_compare_contents_not_names(small_config, tmp_path, change, match):
    """A reference map passed as a path, or copied under another name, is the reference map
    (its content sha256, as the manifest pins it): a protocol leak is refused either way
    (`TrainingRun` checks it first, before any cache is built)."""
    from wayfinder_jax.experiments.runner import check_trainable

    config = dataclasses.replace(small_config, **change(tmp_path))
    with pytest.raises(ValueError, match=match):
        check_trainable(config)
