"""imrisk.consumers.analysis."""
