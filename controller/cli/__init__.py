"""Layer 5, the command line: `rescue-ctl` and its commands, one module per command group.

`app` (the application, the entry point and its exit codes), `checks` (values checked where they
enter), `console`, and a module per command: `scenario`, `evaluate`, `train`, `sitl`, `run`,
`replay`, `experiment`, `sweep`, `recover`, `bench`; `autopilot` (`--autopilot` and `--px4`)
and `cluster` (`--ray`). It may import every layer below; nothing imports it.
"""
