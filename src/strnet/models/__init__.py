"""Policies and their building blocks (DESIGN.md section 4)."""
