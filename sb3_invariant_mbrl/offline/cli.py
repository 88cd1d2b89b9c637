"""``python -m sb3_invariant_mbrl.offline {collect,evaluate,mask,shift,parents}``: model test error from saved buffers."""

import sys
from collections.abc import Sequence

from sb3_invariant_mbrl.offline.commands import COMMANDS
from sb3_invariant_mbrl.offline.parser import build_parser

__all__ = ["COMMANDS", "build_parser", "main"]


def main(argv: Sequence[str] | None = None) -> int:
    """
    Run one command. Bad arguments exit through argparse (status 2, one ``error:`` line); bad input found while
    running (a file, a size, a trainer, an env) and unwritable outputs print one ``error:`` line and return 2.
    """
    args = build_parser().parse_args(argv)
    if args.threads:
        import torch as th

        th.set_num_threads(args.threads)
    from sb3_invariant_mbrl.offline.errors import OfflineInputError

    try:
        COMMANDS[args.command](args)
    except (OfflineInputError, OSError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    return 0
