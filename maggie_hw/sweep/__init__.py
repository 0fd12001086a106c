"""Sweeps: many runs of the protocol over personalities, scenarios and seeds.

A spec (:mod:`.spec`) names them; a backend (:mod:`.backends`) runs them here, in local
processes or as Ray tasks; a results table (:mod:`.table`) keeps each as it finishes, so a
sweep resumes; :mod:`.search` is the Optuna search over ranges; :mod:`.summary` the means.
"""
