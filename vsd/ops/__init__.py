"""Operating vsd as a service: sd_notify (notify.py), the systemd watchdog pinger
(watchdog.py) and journald-friendly logging (journal.py).  No dependency beyond the stdlib."""
