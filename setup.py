"""Packs the top-level `reference_maps/` into built wheels as `wayfinder_jax/_reference_maps/`.

`reference_maps/` stays the only copy in git (the generators rewrite it in a checkout); this
hook copies it into the build folder only, so nothing is duplicated in the source tree. All
other metadata lives in pyproject.toml; `MANIFEST.in` puts `reference_maps/` into an sdist so
that a wheel built from the sdist carries the maps too.
"""

import shutil
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

SOURCE = Path(__file__).resolve().parent / "reference_maps"
TARGET = ("wayfinder_jax", "_reference_maps")  # wayfinder_jax.world.maps.PACKAGED_REFERENCE
PATTERNS = ("manifest.json", "*.npz", "paths/*.npz")


class BuildPyWithReferenceMaps(build_py):
    """`build_py` that also copies the reference maps, their manifest and the committed path
    sets into the built package (not for editable installs, which read the checkout)."""

    def run(self):
        super().run()
        if getattr(self, "editable_mode", False):
            return
        if not (SOURCE / "manifest.json").is_file():
            raise SystemExit(f"cannot build wayfinder-jax: {SOURCE / 'manifest.json'} is missing "
                             "(the wheel must carry the reference maps; build from a checkout "
                             "or from an sdist that includes reference_maps/)")
        target = Path(self.build_lib, *TARGET)
        shutil.rmtree(target, ignore_errors=True)  # drop files left by an earlier build
        for pattern in PATTERNS:
            for src in sorted(SOURCE.glob(pattern)):
                dst = target / src.relative_to(SOURCE)
                dst.parent.mkdir(parents=True, exist_ok=True)
                self.copy_file(str(src), str(dst))


setup(cmdclass={"build_py": BuildPyWithReferenceMaps})
