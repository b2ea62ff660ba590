"""MultiCALFOptions: every option is documented wherever the options are listed, and the config keys it reads."""

from __future__ import annotations

import dataclasses
import inspect

import pytest

from torchrl_multicalf import MultiCALFModule, MultiCALFTransform
from torchrl_multicalf.functional import COMPARATORS
from torchrl_multicalf.modules.options import CONFIG_KEYS, MultiCALFOptions
from torchrl_multicalf.modules.rule import MultiCALFRule

FIELDS = [f.name for f in dataclasses.fields(MultiCALFOptions)]


@pytest.mark.parametrize("owner", [MultiCALFRule, MultiCALFModule])
def test_option_lists_name_every_field(owner):
    doc = inspect.getdoc(owner)
    missing = [name for name in FIELDS if f"``{name}``" not in doc]
    assert missing == [], f"{owner.__name__}'s docstring omits {missing}"


def test_options_docstring_documents_every_field_and_comparator():
    doc = inspect.getdoc(MultiCALFOptions)
    assert [name for name in FIELDS if f"{name} (" not in doc] == []
    assert [c for c in COMPARATORS if f'``"{c}"``' not in doc] == []


def test_from_mapping_says_what_it_reads():
    doc = inspect.getdoc(MultiCALFOptions.from_mapping)
    assert [key for key in CONFIG_KEYS if f"``{key}``" not in doc] == []


def test_transform_takes_the_options():
    assert "options" in inspect.signature(MultiCALFTransform).parameters
