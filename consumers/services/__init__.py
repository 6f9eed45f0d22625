"""imrisk.consumers.services."""
