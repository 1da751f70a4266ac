"""File formats: each reader validates, each writer is atomic."""
