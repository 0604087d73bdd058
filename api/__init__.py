"""The HTTP service (FastAPI + uvicorn + pydantic): ``service.create_app`` wires the routers of ``routes/``."""
