"""Conformance suites: the serial boards (ICD sections 1-3) and the CAN nodes (section 6)."""
