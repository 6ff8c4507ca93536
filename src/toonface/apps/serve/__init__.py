"""``toonface serve``: the web page and HTTP API (command.py: the CLI; app.py: the FastAPI app;
jobs.py: the queue, the worker processes and the job folders; worker.py: one worker process;
static/: the page)."""
