"""GDN client: the SDK (`GraspClient`, `AsyncGraspClient`) and the PyBullet pick executor.

The SDK's names are imported lazily, so `gdn --help` (which imports `gdn_client.cli`) does not
need httpx or pydantic installed.
"""

from typing import Any

__all__ = ["AsyncGraspClient", "GraspClient", "GraspResult", "GraspServiceError", "RetryPolicy"]


def __getattr__(name: str) -> Any:
    if name in __all__:
        from gdn_client import sdk

        return getattr(sdk, name)
    raise AttributeError(f"module 'gdn_client' has no attribute {name!r}")
