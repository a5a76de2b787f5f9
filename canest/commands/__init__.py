"""Subcommands of `canest`: one module each, exposing `register(subparsers) -> None`.

`register` adds the command's parser to `subparsers` and sets its handler with
`parser.set_defaults(func=...)`, where `func(args: argparse.Namespace) -> int` returns the exit
code. Import heavy dependencies inside `func`, so that `canest --help` stays fast. List the
module in `canest.cli.COMMANDS`.
"""
