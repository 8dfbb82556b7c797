"""Executors: where the chunks of a workspace run are solved (one file per kind)."""
