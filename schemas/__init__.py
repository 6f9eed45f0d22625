"""imrisk.schemas."""
