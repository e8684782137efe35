"""Audit of past plans: input snapshots of jobs, search, reruns from a snapshot, plan diffs,
commissioning records and the who-did-what log.

- :mod:`cellsvc.audit.snapshot` — what a job used, frozen at submission (store + pure parts)
- :mod:`cellsvc.audit.rerun` — the ``rerun`` job type: re-plan from a snapshot, compare bytes
- :mod:`cellsvc.audit.diff` — differences of two plans (pure, no database)
- :mod:`cellsvc.audit.log` — the audit event log (record / list)
"""
