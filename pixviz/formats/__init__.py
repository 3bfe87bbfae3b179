"""Readers and writers of the on-disk formats a scene folder can hold (SPEC.md, "Scene directory")."""
