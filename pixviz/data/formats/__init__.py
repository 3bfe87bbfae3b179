"""Readers and writers of the formats a scene comes in: COLMAP text, Cambridge Landmarks, NVM, split lists."""
