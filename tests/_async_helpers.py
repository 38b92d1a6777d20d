"""Small asyncio helpers of the tests that drive MAVSDK (its telemetry is async iterators)."""

from __future__ import annotations

import asyncio


async def first_matching(aiter, cond, timeout: float):
    """The first item of the async iterator ``aiter`` for which ``cond(item)`` holds, within ``timeout`` s
    (``asyncio.TimeoutError`` otherwise)."""

    async def run():
        async for item in aiter:
            if cond(item):
                return item

    return await asyncio.wait_for(run(), timeout)
