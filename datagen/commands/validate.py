"""``datagen validate DIR``: check a received dataset; exit 1 on any failed check."""

from __future__ import annotations

import argparse
import json

NAME = "validate"
HELP = "check a received dataset against its schema, checksums and statistics"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dir", help="dataset directory (holds manifest.json)")
    parser.add_argument("--json", action="store_true", help="print the checks as JSON")
    parser.add_argument("--strict", action="store_true",
                        help="also fail when a raw reward component is constant (sigma 0) over the rl split")


def run(args: argparse.Namespace) -> int:
    from datagen.dataset.validate import report, validate

    checks = validate(args.dir, strict=args.strict)
    if args.json:
        print(json.dumps([{"check": c.name, "ok": c.ok, "problems": c.problems} for c in checks], indent=2))
    else:
        print(report(checks))
    return 0 if all(c.ok for c in checks) else 1
