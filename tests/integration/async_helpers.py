"""Helpers for tests that drive MAVSDK's async generators."""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator, Callable
from typing import Any


async def first(gen: AsyncIterator[Any], cond: Callable[[Any], bool] = lambda x: True,
                timeout: float = 20.0) -> Any:
    """The first item of an async generator satisfying ``cond`` (asyncio.TimeoutError after ``timeout`` s)."""

    async def take() -> Any:
        async for item in gen:
            if cond(item):
                return item
        return None

    return await asyncio.wait_for(take(), timeout)
