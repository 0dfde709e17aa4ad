"""The whole study as cached, resumable steps (``explorer run``)."""
