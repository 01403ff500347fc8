"""Speed and timing measurements: ``hil bench NAME`` (targets live here, not in the tests)."""
