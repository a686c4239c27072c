"""`python -m controller.cli`: the same entry point as the installed `rescue-ctl`."""

from controller.cli.app import main

main()
