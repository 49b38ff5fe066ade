"""What every part of the API shares: its error and the Literal types of choice strings."""

from __future__ import annotations

from typing import Literal

__all__ = ["ApiError", "Engine", "Role", "Strategy", "Units"]

Engine = Literal["internal", "sumo"]
# 'cooperative' (one M_k per CAV run, cut into M_5 + rest), 'non-cooperative' (all M_1), or a
# partition such as '2-2-1' (a str) that sums to the run's length
Strategy = Literal["cooperative", "non-cooperative"] | str
Role = Literal["leader", "cav", "hdv"]
Units = Literal["m", "ft"]
Number = float | None


class ApiError(ValueError):
    """Input the API cannot use; the message names the setting and the value, in the one line
    the command line prints. ``option``: the command-line option the input is given with
    (e.g. '--leader'), whose name then heads the message; ``message``: the rest."""

    def __init__(self, message: str, option: str | None = None) -> None:
        super().__init__(f"Invalid value for {option}: {message}" if option else message)
        self.message = message
        self.option = option
