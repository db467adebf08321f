"""Jobs built from the stages: ``batch`` (many ``generate`` runs on Ray)."""
