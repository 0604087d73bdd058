"""The HTTP service (FastAPI + uvicorn + pydantic): built by the service issue."""
