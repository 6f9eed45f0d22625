"""imrisk.producers."""
