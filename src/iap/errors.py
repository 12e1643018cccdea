"""Error hierarchy. Every message names the field, what was expected and what came.

- :class:`IapError` is the base of every error iap raises on purpose (the CLI prints
  it as one line, exit code 2). ``field`` is the dotted path of what was wrong, if a
  field was (None for an error about a file or a device as a whole).
- :class:`FieldError`: a value at a field path is not what was expected. Its domain
  kinds: :class:`ScenarioError` (a scenario's fields; :class:`ModelError` when the
  platform they describe cannot be built) and :class:`CampaignError` (a campaign's
  settings, folder and stored results). The bus and PX4 errors (``iap.bus.codec``,
  ``iap.bus.dbc``, ``iap.bus.secoc``, ``iap.px4.mavlink``) derive from IapError too.
- Command-line options are the CLI's: ``iap.cli.errors.OptionError`` (a FieldError
  whose field is an option); the CLI turns a CampaignError into one that names the
  option that set the field.
"""

from __future__ import annotations

#: Longest value shown in an error line (characters of its repr).
MAX_SHOWN = 200


class IapError(Exception):
    """Base of all errors iap raises on purpose (the CLI prints them as one line)."""

    field: str | None = None  # dotted path of the offending field, if one was


def shown(value: object) -> str:
    """``repr(value)``, cut to MAX_SHOWN characters (a 5000-deep array, a megabyte string)."""
    text = repr(value)
    return text if len(text) <= MAX_SHOWN else text[: MAX_SHOWN - 5] + " ..."


class FieldError(IapError):
    """The value at ``field`` is not what was expected: ``<source>: <kind> '<field>':
    expected <expected>, got <got>``."""

    kind = "field"  # how the message names the field

    def __init__(self, field: str, expected: str, got: object, source: str | None = None):
        self.field, self.expected, self.got, self.source = field, expected, got, source
        where = f"{source}: " if source else ""
        super().__init__(
            f"{where}{self.kind} '{field}'{self._via()}: expected {expected}, got {shown(got)}"
        )

    def _via(self) -> str:
        return ""


class ScenarioError(FieldError):
    """A scenario (file or object) is invalid."""

    def __init__(
        self,
        field: str,
        expected: str,
        got: object,
        source: str | None = None,
        option: str | None = None,
    ):
        """``option``: the command-line option that set the field, if one did."""
        self.option = option
        super().__init__(field, expected, got, source)

    def _via(self) -> str:
        return f" (option {self.option})" if self.option else ""


class ModelError(ScenarioError):
    """The platform described cannot be built into a valid model (e.g. rank of B < 6)."""


class OutputError(FieldError):
    """An output folder or file cannot be written where asked (``out_dir``, ...)."""


class CampaignError(FieldError):
    """A campaign's settings (``vary.<field>``, ``randomize``, ``index``, ...), its folder
    or its stored results are not what was expected."""
