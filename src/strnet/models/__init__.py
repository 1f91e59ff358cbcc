"""Policies and their building blocks (docs/design.md, "Models")."""
