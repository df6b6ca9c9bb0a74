"""The HTTP face: FastAPI, built by :func:`hdmap.api.app.create_app`, versioned under /v1."""
