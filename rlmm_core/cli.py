"""Shared CLI plumbing: subcommands as modules, user mistakes as one line and exit 2.

Each command module exposes ``NAME``, ``HELP``, ``add_arguments(parser)`` and
``run(args) -> int``. Modules are imported only when their command runs, so ``--help``
stays fast and a broken optional dependency cannot take down unrelated commands.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from rlmm_core.errors import UserError

#: What a command may raise for a user's mistake: ours, and a path that is missing or not readable.
USER_ERRORS = (UserError, FileNotFoundError, PermissionError, IsADirectoryError)


def main_for(prog: str, description: str, commands: dict[str, tuple[str, str]], argv=None) -> int:
    """Build the parser from ``commands`` (name -> (module path, help)) and dispatch."""
    parser = argparse.ArgumentParser(prog=prog, description=description)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    argv = list(sys.argv[1:] if argv is None else argv)
    chosen = next((a for a in argv if not a.startswith("-")), None)
    for name, (module, help_text) in commands.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        if name == chosen:
            mod = importlib.import_module(module)
            mod.add_arguments(p)
            p.set_defaults(_module=mod)
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    try:
        return int(args._module.run(args) or 0)
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
    except USER_ERRORS as e:  # one clear line, no traceback
        msg = str(e) if not isinstance(e, OSError) or not e.filename else f"{e.strerror}: {e.filename}"
        print(f"{prog} {args.command}: error: {msg}", file=sys.stderr)
        return 2
