"""The ground floor: plumbing that ``planner``, ``datagen`` and ``training`` all stand on.

Imports only point down: this package imports none of the three (``tests/test_layers.py``
checks it), ``planner`` imports no ``datagen`` or ``training``, ``datagen`` no ``training``.

- ``errors``: ``UserError``, the one base of every mistake a user can fix (one line, exit 2);
- ``cli``: subcommands as modules, user errors as one line;
- ``config``: the one strict loader of typed configs from TOML tables;
- ``geometry``: small frame helpers (SE(2) base frames, wxyz quaternions, the unicycle arc).
"""
