"""A client node whose executor spins in a background thread: the one way this package calls
services (the ``ReachClient`` helper, the node benches and the tests all use it).

Each :class:`SpinningNode` has its own rclpy context, so several can live in one process; a
call is ``call_async`` plus an event the executor thread sets, which keeps the caller's thread
free of rclpy's executor.
"""

from __future__ import annotations

import threading
from typing import Any

import rclpy
from rclpy.context import Context
from rclpy.exceptions import InvalidHandle
from rclpy.executors import (
    ExternalShutdownException,
    ShutdownException,
    SingleThreadedExecutor,
)
from rclpy.node import Node

__all__ = ["SpinningNode"]


class SpinningNode:
    """An rclpy node in its own context, spun by a :class:`SingleThreadedExecutor` thread."""

    def __init__(self, name: str):
        self.context = Context()
        rclpy.init(context=self.context)
        self.node = Node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()
        self._clients: dict[tuple[type, str], Any] = {}
        self._lock = threading.Lock()

    def _spin(self) -> None:
        """``executor.spin()``, except that an entity destroyed from another thread while the
        executor builds its wait set (rclpy raises ``InvalidHandle`` in this thread then) does
        not end the thread: the next wait set no longer holds it."""
        while self.context.ok():
            try:
                self.executor.spin_once()  # raises ShutdownException once shut down
            except (ExternalShutdownException, ShutdownException):
                return
            except InvalidHandle:
                continue

    def client(self, srv_type: type, name: str, timeout: float | None = None, **kwargs: Any):
        """A cached service client for ``name``; with ``timeout``, after waiting for the
        service (``TimeoutError`` if it does not appear)."""
        with self._lock:
            client = self._clients.get((srv_type, name))
            if client is None:
                client = self.node.create_client(srv_type, name, **kwargs)
                self._clients[(srv_type, name)] = client
        if timeout is not None and not client.wait_for_service(timeout_sec=timeout):
            raise TimeoutError(f"service {name} is not available within {timeout} s")
        return client

    def call_client(self, client, request: Any, timeout: float) -> Any:
        """One call on ``client``; ``TimeoutError`` (the request withdrawn) after ``timeout``."""
        done = threading.Event()
        future = client.call_async(request)
        future.add_done_callback(lambda _: done.set())
        if not done.wait(timeout):
            client.remove_pending_request(future)
            raise TimeoutError(f"{client.srv_name} did not answer within {timeout} s")
        return future.result()

    def call(self, srv_type: type, name: str, request: Any, timeout: float = 10.0) -> Any:
        """Wait for the service ``name`` and call it once (``TimeoutError`` either way)."""
        return self.call_client(self.client(srv_type, name, timeout), request, timeout)

    def first_message(self, msg_type: type, topic: str, timeout: float, predicate=None,
                      qos: Any = 10) -> Any | None:
        """The first message on ``topic`` (a fresh subscription with ``qos``) that satisfies
        ``predicate`` within ``timeout`` seconds, or None."""
        box: list[Any] = []
        got = threading.Event()

        def on_msg(msg: Any) -> None:
            if not got.is_set() and (predicate is None or predicate(msg)):
                box.append(msg)
                got.set()

        sub = self.node.create_subscription(msg_type, topic, on_msg, qos)
        try:
            got.wait(timeout)
        finally:
            self.node.destroy_subscription(sub)
        return box[0] if box else None

    def close(self) -> None:
        """Stop the executor thread and shut the context down."""
        self.executor.shutdown(timeout_sec=5.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)
        self._thread.join(5.0)
