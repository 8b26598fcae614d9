"""Start-up time of the `wayfinder` command and of a light import, in fresh processes.

    python bench/cli_startup.py [--quick] [--repeats 5]

value: median wall seconds of `wayfinder --help` in a fresh Python process (target < 1 s on
2 cores); also printed: `import wayfinder_jax.base.config` and `import wayfinder_jax` (both lazy:
no jax until a name that needs it is used). baseline: `import jax` alone in a fresh process,
same run (what every command paid before the package's imports were made lazy).
ratio = value / baseline. `--quick`: 3 repeats. Ends with one JSON line.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time


def wall(code: str, repeats: int) -> float:
    """Median wall seconds of `python -c code` in fresh processes."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        subprocess.run([sys.executable, "-c", code], check=True, capture_output=True)
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    repeats = 3 if args.quick else args.repeats
    help_s = wall("import sys; from wayfinder_jax.cli import main\n"
                  "sys.argv = ['wayfinder', '--help']\n"
                  "try:\n    main()\nexcept SystemExit:\n    pass", repeats)
    config_s = wall("import wayfinder_jax.base.config", repeats)
    package_s = wall("import wayfinder_jax", repeats)
    jax_s = wall("import jax", repeats)
    print(f"wayfinder --help {help_s:.3f} s, import wayfinder_jax.base.config {config_s:.3f} s, "
          f"import wayfinder_jax {package_s:.3f} s; import jax alone {jax_s:.3f} s "
          f"(median of {repeats})", file=sys.stderr)
    print(json.dumps({"metric": "wayfinder_help_s", "value": round(help_s, 3), "unit": "s",
                      "baseline": round(jax_s, 3), "ratio": round(help_s / jax_s, 3)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
