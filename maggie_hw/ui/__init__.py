"""Terminal presentation: progress and tables (rich)."""
