"""The localisation experiment by role: :mod:`.episode` (policy, recording, the estimators
on one episode), :mod:`.settings` (each preset's setting, the KISS-ICP comparator, overrides),
:mod:`.store` (episode files, resume, numeric environment) and :mod:`.result` (summary and
tables); :mod:`evaluation.experiments.localization_ate` runs it (the calibration run
included) and is its command line."""
