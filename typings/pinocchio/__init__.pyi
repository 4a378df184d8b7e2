# Pinocchio's Python API lives in a compiled Boost.Python module (pinocchio_pywrap_default) that ships no type
# stubs, so a type checker cannot see the names it exports. This incomplete stub (PEP 484 module __getattr__)
# types them all as Any; the real package is found through extraPaths in pyproject.toml [tool.pyright].
from typing import Any

def __getattr__(name: str) -> Any: ...
