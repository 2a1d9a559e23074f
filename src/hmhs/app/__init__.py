"""Application layer: the bodies of the ``hmhs`` commands (files, tables, figures, progress).

``hmhs.cli`` declares the commands (typer) and calls one function here per command; the
functions check their arguments and output paths first (:mod:`hmhs.app.paths`), then do the
work with the library (which returns results and neither prints nor writes files), then write
and print. Modules:

- :mod:`hmhs.app.output`: the one output-path check of every command, figure and JSON writers;
- :mod:`hmhs.app.run`: ``hmhs run intersection``, ``hmhs run four-way``, ``hmhs run --config``;
- :mod:`hmhs.app.evaluate`: ``hmhs evaluate`` (Monte Carlo campaigns);
- :mod:`hmhs.app.falsify`: ``hmhs falsify``;
- :mod:`hmhs.app.figure`: ``hmhs figure example3``;
- :mod:`hmhs.app.files`: ``hmhs init``, ``hmhs check``, ``hmhs analyze``;
- :mod:`hmhs.app.campaign_report`: campaign/falsification tables, metrics.json, figures;
- :mod:`hmhs.app.report`: ``hmhs report DIR`` (one self-contained HTML page per result folder);
- :mod:`hmhs.app.sumo`: ``hmhs sumo run``, ``hmhs sumo evaluate`` (extra ``hmhs[sumo]``).

Nothing in the library imports this package.
"""
