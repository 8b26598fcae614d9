"""`wayfinder maps`, `wayfinder cache build`, `wayfinder paths`."""

from __future__ import annotations

import json


def register(sub) -> None:
    p = sub.add_parser("maps", help="list the reference maps (or regenerate them)")
    p.add_argument("--json", action="store_true", help="print the manifest as JSON")
    p.add_argument("--generate", action="store_true",
                   help="regenerate reference_maps/*.npz, manifest.json and docs/maps/*.png")
    p.set_defaults(run=_maps)


def _maps(args) -> int:
    from wayfinder_jax.world.maps import MANIFEST, REFERENCE_DIR

    if args.generate:
        from wayfinder_jax.world.generate import write_reference_maps

        write_reference_maps()
    manifest = REFERENCE_DIR / MANIFEST
    entries = json.loads(manifest.read_text())["maps"] if manifest.exists() else {}
    if args.json:
        print(json.dumps(entries, indent=2))
        return 0
    for name, e in sorted(entries.items()):
        print(f"{name:14s} {e['size'][0]}x{e['size'][1]} free {e['free_fraction']:.3f} "
              f"seed {e['seed']} sha256 {e['sha256'][:12]}")
    return 0
