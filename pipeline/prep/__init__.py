"""Data preparation: ingest, validation (Great Expectations), windowing, augmentation."""
