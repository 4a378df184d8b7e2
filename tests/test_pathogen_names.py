"""Pathogen names as typed: species, common names, whole words; never a silent substring."""

from __future__ import annotations

import pytest

from app.dose.pathogen_names import resolve_species
from app.exceptions import InputError

SPECIES = ["Escherichia coli", "Staphylococcus aureus", "Staphylococcus aureus phage", "Staphylococcus albus -1",
           "Vaccinia virus", "Influenza virus", "Ebola Sudan (seed paper)", "SARS-CoV-2", "Human coronavirus",
           "Clostridioides difficile spores"]  # fmt: skip


@pytest.mark.parametrize(
    ("name", "species"),
    [("escherichia COLI", "Escherichia coli"), ("E. coli", "Escherichia coli"), ("covid-19", "SARS-CoV-2"),
     ("MRSA", "Staphylococcus aureus"), ("c diff", "Clostridioides difficile spores"),
     ("ebola", "Ebola Sudan (seed paper)"), ("coli", "Escherichia coli")],
)  # fmt: skip
def test_names_that_mean_one_organism(name: str, species: str) -> None:
    """The species' own name, a common name or the words of exactly one species resolve to it."""
    assert resolve_species(name, SPECIES) == species


@pytest.mark.parametrize(
    ("name", "match"),
    [("virus", r"'virus' is ambiguous: it fits 2 organisms: 'Influenza virus', 'Vaccinia virus'"),
     ("staph", r"'staph' is ambiguous: it fits 3"), ("Ebloa", r"did you mean 'Ebola Sudan \(seed paper\)'"),
     ("esch", r"did you mean 'Escherichia coli'"), ("", "empty"), ("zzzz", r"unknown pathogen 'zzzz'")],
)  # fmt: skip
def test_names_that_do_not_are_refused(name: str, match: str) -> None:
    """Several organisms are listed, a typo or a prefix gets a suggestion, nothing is taken silently."""
    with pytest.raises(InputError, match=match):
        resolve_species(name, SPECIES)
