"""arc6d benchmark harness: YCB-Video readers, initialization sources, runner, reports and the ``bench`` CLI."""
