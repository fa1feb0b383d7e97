"""Help text of the ``inspect-env`` subcommands: every option shows its default.

``HelpFormatter`` appends ``(default: X)`` to an option's help unless the help already names its
default or the option has none (a flag that is off, a value that is unset); a float default
is shown to 6 significant digits (0.333333, not 0.33333333333333337).
"""

from __future__ import annotations

import argparse


class HelpFormatter(argparse.HelpFormatter):
    """argparse's formatter, with each option's default appended where the help lacks it."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = action.help or ""
        default = action.default
        unset = default is None or default is False or default is argparse.SUPPRESS
        if action.option_strings and "default" not in text and not unset and default != []:
            shown = f"{default:.6g}" if isinstance(default, float) else "%(default)s"
            text += f" (default: {shown})"
        return text
