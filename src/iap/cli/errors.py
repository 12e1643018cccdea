"""Errors about command-line options, and the translation of library errors into them.

Library code names what was wrong by its field path (``CampaignError("vary.mass_scale",
...)``); only the CLI knows which option set that field. :func:`options` re-raises a
library :class:`~iap.errors.CampaignError` as an :class:`OptionError` naming the option.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from contextlib import contextmanager

from iap.errors import CampaignError, FieldError


class OptionError(FieldError):
    """A command-line option (or argument) has a value that is not what was expected."""

    kind = "option"


@contextmanager
def options(by_field: Mapping[str, str]) -> Iterator[None]:
    """Turn a CampaignError raised inside into an OptionError naming its option.

    ``by_field``: the first part of the field path -> the option, e.g.
    ``{"vary": "--vary", "index": "--index"}``; the rest of the path follows the option
    (``vary.mass_scale`` -> ``--vary mass_scale``). A field not in the table passes
    through unchanged.
    """
    try:
        yield
    except CampaignError as err:
        head, _, rest = (err.field or "").partition(".")
        if head not in by_field:
            raise
        option = f"{by_field[head]} {rest}".strip()
        raise OptionError(option, err.expected, err.got, err.source) from err
