"""imrisk.consumers."""
