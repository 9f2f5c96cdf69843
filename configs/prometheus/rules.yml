# Recording and alerting rules for fractune daemons.
# Check: `promtool check rules configs/prometheus/rules.yml`;
# unit tests: `promtool test rules configs/prometheus/rules.test.yml`.
groups:
  - name: fractune-recording
    rules:
      - record: fractune:loop_overruns:rate5m
        expr: rate(fractune_loop_overruns_total[5m])
      - record: fractune:loop_period_error_seconds:p99_5m
        expr: >
          histogram_quantile(0.99,
            sum by (instance, axis, le) (rate(fractune_loop_period_error_seconds_bucket[5m])))
      - record: fractune:loop_ticks:rate1m
        expr: rate(fractune_loop_ticks_total[1m])

  - name: fractune-alerts
    rules:
      - alert: FractuneLoopOverruns
        # More than one tick in 100 overran its deadline, for 2 minutes.
        expr: >
          rate(fractune_loop_overruns_total[1m])
            > on (instance, job, axis) 0.01 * fractune_loop_rate_hertz
        for: 2m
        labels:
          severity: warning
        annotations:
          summary: "{{ $labels.instance }} axis {{ $labels.axis }}: loop ticks overrun their deadline"
          description: "{{ $value | humanize }} overruns/s (more than 1 % of the ticks) for 2 minutes: the machine is overloaded or the loop rate too high."

      - alert: FractuneDriveDisconnected
        expr: fractune_drive_connected == 0
        for: 10s
        labels:
          severity: critical
        annotations:
          summary: "{{ $labels.instance }} axis {{ $labels.axis }}: drive link down"
          description: "The daemon has no link to the drive; the axis holds its safe output."

      - alert: FractuneAxisInSafeState
        expr: fractune_axis_safe_state == 1
        for: 10s
        labels:
          severity: critical
        annotations:
          summary: "{{ $labels.instance }} axis {{ $labels.axis }}: in its safe state"
          description: "The axis holds its safe output (a fault, a lost drive, or a drive that never answered); `fractune ctl status {{ $labels.axis }}` says why, `fractune ctl rearm {{ $labels.axis }}` re-arms it."

      - alert: FractuneValidationRollback
        expr: increase(fractune_validation_rollbacks_total[15m]) > 0
        labels:
          severity: warning
        annotations:
          summary: "{{ $labels.instance }} axis {{ $labels.axis }}: an applied retune was rolled back"
          description: "The validation window rolled an applied controller back in the last 15 minutes; the stage's report says which limit it crossed."

      - alert: FractuneDown
        expr: up{job="fractune"} == 0
        for: 1m
        labels:
          severity: critical
        annotations:
          summary: "{{ $labels.instance }}: fractune metrics unreachable"
          description: "Prometheus cannot scrape the daemon: it is down, or metrics_listen is not set."
