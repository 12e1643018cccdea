"""Errors about command-line options, and the translation of library errors into them.

Library code names what was wrong by its field path (``CampaignError("vary.mass_scale",
...)``, ``OutputError("out_dir", ...)``); only the CLI knows which option set that
field. :func:`options` re-raises such a library error as an :class:`OptionError` naming
the option. Scenario errors keep their scenario field (the option that set one, if any,
is in their message already).
"""

from __future__ import annotations

import re
from collections.abc import Iterator, Mapping
from contextlib import contextmanager

from iap.errors import FieldError, ScenarioError


class OptionError(FieldError):
    """A command-line option (or argument) has a value that is not what was expected."""

    kind = "option"


@contextmanager
def options(by_field: Mapping[str, str]) -> Iterator[None]:
    """Turn a library FieldError raised inside into an OptionError naming its option.

    ``by_field``: the first part of the field path -> the option, e.g.
    ``{"vary": "--vary", "index": "--index"}``; the rest of the path follows the option
    (``vary.mass_scale`` -> ``--vary mass_scale``, ``links[1]`` -> ``--links[1]``). A
    field not in the table passes through unchanged.
    """
    try:
        yield
    except FieldError as err:
        field = err.field or ""
        head = re.match(r"[A-Za-z_]\w*", field)
        name, rest = (head.group(0), field[head.end() :]) if head else ("", field)
        if isinstance(err, ScenarioError | OptionError):
            raise
        if name in by_field:  # links[1] -> --links[1]; vary.mass_scale -> --vary mass_scale
            option = by_field[name] + (" " + rest[1:] if rest.startswith(".") else rest)
        else:
            raise
        raise OptionError(option, err.expected, err.got, err.source) from err
