"""The `learn` pipeline (three MA-ROESL phases), the SDS-style baseline, run directories and reports."""
