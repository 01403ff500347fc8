"""The ``hil`` command line and the bench tools."""
