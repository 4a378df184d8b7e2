"""uvbot: plan, execute and verify UV-C surface disinfection with a mobile manipulator."""

__version__ = "0.1.0"
