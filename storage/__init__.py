"""MCAP episode logs with Foxglove schemas and the SQLite episode index: built by the service/storage issue."""
