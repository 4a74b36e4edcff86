"""Shared helpers of every layer: errors, file I/O, params.yaml, parallel work, cost."""
