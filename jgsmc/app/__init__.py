"""The application on top of the kernel: configs, run folders, reports, plots, commands.

Nothing in ``jgsmc`` outside this package imports it.
"""
