"""The live view and recordings of a run (Rerun), and exports for other viewers."""
