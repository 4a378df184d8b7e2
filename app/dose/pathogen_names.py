"""Pathogen names as people type them: exact names, common names and abbreviations, and refusals that help.

A name resolves to one organism (species) or it is refused: an ambiguous name lists the candidates, an
unknown one suggests close spellings. A substring is never taken silently ("virus" is not Vaccinia).
"""

from __future__ import annotations

import difflib
import re
from collections.abc import Iterable

from app.exceptions import InputError

COMMON_NAMES: dict[str, str] = {
    "sars-cov-2": "SARS-CoV-2",
    "sars cov 2": "SARS-CoV-2",
    "covid": "SARS-CoV-2",
    "covid-19": "SARS-CoV-2",
    "covid19": "SARS-CoV-2",
    "2019-ncov": "SARS-CoV-2",
    "e. coli": "Escherichia coli",
    "e.coli": "Escherichia coli",
    "e coli": "Escherichia coli",
    "ecoli": "Escherichia coli",
    "mrsa": "Staphylococcus aureus",
    "s. aureus": "Staphylococcus aureus",
    "staph aureus": "Staphylococcus aureus",
    "c. diff": "Clostridioides difficile spores",
    "c.diff": "Clostridioides difficile spores",
    "c diff": "Clostridioides difficile spores",
    "cdiff": "Clostridioides difficile spores",
    "c. difficile": "Clostridioides difficile spores",
    "clostridium difficile": "Clostridioides difficile spores",
    "ebola": "Ebola Sudan (seed paper)",
    "ebola sudan": "Ebola Sudan (seed paper)",
    "tb": "Mycobacterium tuberculosis",
    "flu": "Influenza virus",
    "influenza": "Influenza virus",
}
"""Common names and abbreviations (lower case) → the species of the library they stand for. MRSA is
methicillin-resistant S. aureus: resistance to antibiotics does not change its UV sensitivity."""


def _norm(text: str) -> str:
    return re.sub(r"\s+", " ", text.strip().lower())


def _words(text: str) -> list[str]:
    return re.findall(r"[a-z0-9]+", text.lower())


def resolve_species(name: str, species: Iterable[str]) -> str:
    """The one species of ``species`` that ``name`` means.

    Tried in turn: the species' own name (any case), a common name or abbreviation, then the species
    whose name holds every word of ``name`` as a whole word — when exactly one does.

    Args:
        name: What the user typed.
        species: The library's species names.

    Returns:
        The species name.

    Raises:
        InputError: The name is empty, fits several species (they are listed), or none (close
            spellings are suggested).
    """
    names = sorted(set(species))
    key = _norm(name)
    if not key:
        raise InputError("the pathogen name is empty: give a name (e.g. 'Escherichia coli') or use --k")
    by_lower = {s.lower(): s for s in names}
    if key in by_lower:
        return by_lower[key]
    alias = COMMON_NAMES.get(key) or COMMON_NAMES.get(key.replace(" ", ""))
    if alias is not None and alias in names:
        return alias
    words = _words(key)
    hits = [s for s in names if words and all(w in _words(s) for w in words)]
    if len(hits) == 1:
        return hits[0]
    if not hits:  # word prefixes ("staph"): never taken, only listed or suggested
        hits = [s for s in names if words and all(any(x.startswith(w) for x in _words(s)) for w in words)]
        if len(hits) == 1:
            raise InputError(f"unknown pathogen {name!r}; did you mean {hits[0]!r}? (give the full name)")
    if hits:
        shown = ", ".join(repr(s) for s in hits[:12]) + (f" and {len(hits) - 12} more" if len(hits) > 12 else "")
        raise InputError(f"pathogen {name!r} is ambiguous: it fits {len(hits)} organisms: {shown}; give the full name")
    pool = {**{s.lower(): s for s in names}, **{k: v for k, v in COMMON_NAMES.items() if v in names}}
    close = difflib.get_close_matches(key, list(pool), n=6, cutoff=0.6)
    for w in words:  # a misspelt word of a longer name ("ebloa sudan", "staphylococus")
        close += difflib.get_close_matches(w, list(pool), n=3, cutoff=0.75)
        close += [s.lower() for s in names if difflib.get_close_matches(w, _words(s), n=1, cutoff=0.8)]
    suggestions = list(dict.fromkeys(pool[c] for c in close if c in pool))[:5]
    hint = f"; did you mean {', '.join(repr(s) for s in suggestions)}?" if suggestions else "; use --k for a custom k"
    raise InputError(f"unknown pathogen {name!r} ({len(names)} organisms in the library){hint}")
