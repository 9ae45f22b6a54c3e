"""Logs and the live view: the MCAP recorder and reader, the Foxglove live view and its gate."""
