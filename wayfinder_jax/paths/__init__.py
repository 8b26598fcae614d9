"""Optimal-path datasets, one idea per module:

- `paths.pathset`: the device `PathSet` (episodes sorted by difficulty), its jitted
  samplers `sample_path` / `sample_path_at_level`, and `step_limit`;
- `paths.records`: the host `PathRecords` (world coordinates, what is committed), its `.npz`
  file format and checks, and the map identity a set records (`grid_meta`);
- `paths.generate`: labelling (`optimal_counts`), the splits, land and goal masks,
  `make_paths`;
- `paths.committed`: the committed sets (`SetSpec`, `COMMITTED_SETS`, `load_paths`,
  `write_committed_sets`) and the sets a trainer uses (`training_paths`).

The public API (`PathRecords`, `PathSet`, `load_paths`, `make_paths`, `sample_path`) is
exported from `wayfinder_jax` itself; everything else is imported from its module. This
`__init__` exports nothing.
"""
