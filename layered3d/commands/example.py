"""``layered3d example NAME --out DIR``: a small dataset in one input layout, so the README's
import examples run as written (the sample scene rendered by the project)."""

from __future__ import annotations

import argparse
import shlex

from layered3d.commands import command_help
from optimize.examples import EXAMPLES, write_example

#: What to run next on each example (``{input}`` is replaced), as in the README.
NEXT = {
    "folder": "layered3d optimize {input} --grid 9 9 --projection perspective --baseline 140 "
              "--camera-distance 200 --layer-size 120 --layers 5 --thickness 16 --out knight",
    "hci": "layered3d optimize {input} --layer-size 100 --out boxes",
    "stanford": "layered3d optimize {input} --camera-distance 600 --layer-size 120 --out lego",
    "quilt": "layered3d info {input} --projection oblique --fov 35",
    "array": "layered3d optimize {input} --projection oblique --fov 10 --layer-size 60 "
             "--out lf-result",
}


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``example`` subcommand."""
    p = sub.add_parser("example", help=command_help("example"),
                       description=__doc__ + " Layouts: folder (views/), hci (an HCI benchmark "
                       "folder), stanford (a Stanford archive folder), quilt (a Looking Glass "
                       "quilt image in DIR), array (lf.npy in DIR).")
    p.add_argument("name", choices=sorted(EXAMPLES), metavar="NAME",
                   help=f"layout: {', '.join(EXAMPLES)}")
    p.add_argument("--out", required=True, metavar="DIR",
                   help="folder to write (folder, hci, stanford: the dataset itself; quilt, "
                        "array: the folder holding the file)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run ``example``."""
    example = write_example(args.name, args.out)
    print(f"wrote {example.input} ({example.files} file(s)): {example.description}")
    print(f"next: {NEXT[args.name].format(input=shlex.quote(str(example.input)))}")
    return 0
