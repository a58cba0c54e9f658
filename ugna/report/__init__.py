"""Reports: Markdown/JSON tables and matplotlib figures (PNG). Owns formatting, not numbers."""
