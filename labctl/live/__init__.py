"""The operator's live view: a local web page of a running (or recorded) experiment.

:class:`~labctl.live.server.LiveServer` serves the page and a small JSON API over a view
source that keeps the newest tick (never a queue). ``labctl sim/run --live`` run it in a
process of its own (:mod:`labctl.live.process`), which the loop hands each tick through
shared memory (its frames only when a page asked); :class:`~labctl.live.buffer.LiveBuffer`
is the same in the loop's own process. A slow or vanished browser costs the loop nothing. Controls go
through the loop's own command path (:class:`labctl.loop.OperatorCommands`). Needs the
``live`` extra (starlette, uvicorn); importing this package does not.
"""
