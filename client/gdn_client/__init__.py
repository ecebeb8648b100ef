"""GDN client: the SDK (`GraspClient`, `AsyncGraspClient`) and the PyBullet pick executor."""

from gdn_client.sdk import (
    AsyncGraspClient,
    GraspClient,
    GraspResult,
    GraspServiceError,
    RetryPolicy,
)

__all__ = ["AsyncGraspClient", "GraspClient", "GraspResult", "GraspServiceError", "RetryPolicy"]
