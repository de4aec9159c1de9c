"""The browser viewer: ``cadless pick`` (choose work areas on a finished run) and the live view
of ``cadless run --view`` (frames, poses, the growing model, the working volume, the path).

``server`` serves the page in ``static/`` (three.js vendored, nothing loaded from the
internet) and a JSON API; ``pick`` and ``live`` are the two sessions behind it; ``payload``
encodes arrays for the page.
"""
