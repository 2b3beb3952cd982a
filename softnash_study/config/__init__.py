"""What a study is: the protocol (schema + loader), its YAML reading, the schedules, the target paths.

Modules: ``protocol`` (pydantic schema, :func:`~softnash_study.config.protocol.load_protocol`),
``yamlio`` (YAML with line numbers, one-line errors), ``schedule`` (counterbalanced trial
orders), ``targets`` (the target path of a trial, from its seed).
"""
