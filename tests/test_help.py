"""Every option of every command has a help text (units and defaults are in the texts)."""

import argparse

from cosim.cli import build_parser


def _undocumented(p, prefix=""):
    out = []
    for a in p._actions:
        if isinstance(a, argparse._SubParsersAction):
            for name, sp in a.choices.items():
                out += _undocumented(sp, f"{prefix} {name}".strip())
        elif not isinstance(a, argparse._HelpAction) and (not a.help or a.help == argparse.SUPPRESS):
            out.append(f"{prefix}: {'/'.join(a.option_strings) or a.dest}")
    return out


def test_every_option_is_described():
    assert _undocumented(build_parser()) == []
