"""The controller: decision pipeline (SPEC §7–§9), baselines, evaluation and the CLI."""
