"""imrisk.schemas.transport."""
