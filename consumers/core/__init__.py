"""imrisk.consumers.core."""
