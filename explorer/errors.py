"""Errors meant for the user: the command line prints their message, not a traceback."""

from __future__ import annotations


class ExplorerError(Exception):
    """A problem with the user's input or set-up, stated in words the user can act on."""


class MissingToolError(ExplorerError):
    """An external tool (Ipopt, CBMC, a compiler) is not installed or does not work."""

    def __init__(self, tool: str, fix: str, detail: str = "") -> None:
        message = f"{tool} is not available"
        if detail:
            message += f" ({detail})"
        message += f". Fix: {fix}"
        super().__init__(message)
        self.tool = tool
        self.fix = fix


SETUP_COMMAND = "sudo bash scripts/setup.sh"
