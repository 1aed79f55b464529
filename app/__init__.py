"""The poleimage web service: FastAPI app factory, settings, storage, routers."""
