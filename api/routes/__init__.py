"""The service's routes, one router per resource; ``api.service.create_app`` includes them in this order."""

from api.routes import episodes, models, pages, rollout, service, sessions

__all__ = ["ROUTERS"]

ROUTERS = [service.router, models.router, rollout.router, sessions.router, episodes.router, pages.router]
