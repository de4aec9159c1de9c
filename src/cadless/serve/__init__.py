"""``cadless serve``: a warm service for a robot cell (:mod:`cadless.serve.app`, the HTTP API;
:mod:`cadless.serve.jobs`, the scans and their queue; :mod:`cadless.serve.client`, a small
client for ``cadless capture`` and scripts; :mod:`cadless.serve.watch`, the folder-watch mode)."""
