"""The slot-level world of SPEC §1–§6, vectorised over a batch of worlds."""
