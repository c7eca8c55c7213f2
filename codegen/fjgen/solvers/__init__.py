"""The solver kinds of the generated controller, side by side, below ``design.py``.

``reference`` solves box QPs exactly (the yardstick); ``tables`` fills what the C runtime reads;
``cost`` models Cortex-M4F instructions; ``explicit`` computes the certified piecewise-affine law;
``analysis`` draws instances, surveys the iterative kinds and chooses a kind per joint; ``twin``
is the numpy twin of ``runtime_c/``; ``instances`` holds the instance sets the tests and the
firmware harness replay.
"""
