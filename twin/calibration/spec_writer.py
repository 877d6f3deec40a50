"""The calibrated spec: the base spec's TOML text with only the fitted numbers changed.

The text is edited in place by :func:`model_builder.spec_text.edited_spec_text` (comments,
order and layout kept; each changed line ends with its old value), to six significant digits,
and the result must load as a whole configuration (every table checked).
"""

from __future__ import annotations

from collections.abc import Mapping

from model_builder.spec_text import edited_spec_text
from twin.studies.document import configuration_from_text


def checked_spec_text(text: str, values: Mapping[str, float], note: str) -> str:
    """``text`` with the numbers of ``values`` (dotted paths), read back as a configuration.

    Raises
    ------
    SpecError
        If the edited text does not parse back to the base document with the new numbers, or
        does not load as a configuration (naming the field).
    """
    out = edited_spec_text(text, values, note)
    configuration_from_text(out, "<calibrated spec>")
    return out
