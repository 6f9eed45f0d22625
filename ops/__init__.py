"""imrisk.ops."""
