"""The surgeon's console: a page in a browser that shows the run live and takes the operator's
marks, confirmations, pause, resume and stop.

:mod:`spm.console.operator` is the engine's side (no web stack: threads and locks only);
:mod:`spm.console.server` serves the page (Starlette on uvicorn, websockets for the live events;
the ``console`` extra), imported only by ``spm run --console``.
"""
