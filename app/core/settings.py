"""Service settings from ``POLEIMAGE_*`` environment variables, read once through ``get_settings()``."""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="POLEIMAGE_", extra="ignore")

    data_dir: Path = Field(Path("var"), description="where the embedded database and stored files live")
    database_url: str | None = Field(None, description="SQLAlchemy URL; default: SQLite file in data_dir")
    model_path: Path | None = Field(None, description="encoder checkpoint; default: the bundled model")
    max_upload_bytes: int = Field(64 * 1024 * 1024, gt=0, description="largest scan file accepted")

    @field_validator("database_url", mode="before")
    @classmethod
    def _empty_is_default(cls, v: object) -> object:
        return None if v == "" else v

    @property
    def resolved_database_url(self) -> str:
        if self.database_url:
            return self.database_url
        return f"sqlite:///{(self.data_dir / 'poleimage.db').resolve()}"


@lru_cache
def get_settings() -> Settings:
    return Settings()
