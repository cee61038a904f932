"""Explanations: tree drawings, decision paths, skill x subtask matrices."""
