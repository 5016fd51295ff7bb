"""The evaluation protocol for any policy, outcome classification and statistics."""
