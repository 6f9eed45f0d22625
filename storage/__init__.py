"""imrisk.storage."""
