"""`wayfinder report RUN [--out DIR]`: a static HTML report of an eval run directory.

    wayfinder report runs/mini                  # runs/mini/report/index.html
    wayfinder report runs/mini --out /tmp/mini  # elsewhere (state maps linked back to RUN)

Prints the path of `index.html`, the report's size on disk and how long it took to build.
"""

from __future__ import annotations

import time


def main(args) -> int:
    from wayfinder_jax.experiments.report import report_size, write_report

    start = time.perf_counter()
    index = write_report(args.run_path, args.out)
    seconds = time.perf_counter() - start
    print(f"wrote {index} ({report_size(index.parent) / 1e6:.1f} MB on disk, "
          f"built in {seconds:.2f} s); open it in a browser, no server needed")
    return 0


def register(sub) -> None:
    p = sub.add_parser("report", help="write a static HTML report of an eval run directory")
    p.add_argument("run_path", metavar="RUN", help="an eval run directory (`wayfinder eval --out`)")
    p.add_argument("--out", default=None, metavar="DIR",
                   help="the report's folder (default: RUN/report; replaced only when it "
                        "holds exactly a report this command wrote, unchanged)")
    p.set_defaults(run=main)
