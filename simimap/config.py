"""Base for every component's configuration: validated, frozen, unknown keys rejected with the key named."""

from pydantic import BaseModel, ConfigDict


class Config(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
