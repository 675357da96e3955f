"""``python -m services.rl_trainer``: an RQ worker on the ``rl`` queue, configured by DEXFACTORY_* settings."""

from __future__ import annotations

from dexfactory.settings import get_settings
from redis import Redis
from rq import Queue, Worker


def main() -> None:
    connection = Redis.from_url(get_settings().redis_url)
    Worker([Queue("rl", connection=connection)], connection=connection).work()


if __name__ == "__main__":
    main()
