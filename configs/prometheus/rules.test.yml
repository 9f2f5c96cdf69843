# `promtool test rules configs/prometheus/rules.test.yml`: each alert fires
# on the series that should fire it, and only then.
rule_files:
  - rules.yml

evaluation_interval: 5s

tests:
  - interval: 5s
    input_series:
      # 1000 Hz, 20 overruns/s from t = 0 (2 % of the ticks).
      - series: 'fractune_loop_overruns_total{instance="cell:9464", job="fractune", axis="servo"}'
        values: '0+100x60'
      - series: 'fractune_loop_rate_hertz{instance="cell:9464", job="fractune", axis="servo"}'
        values: '1000x60'
      # A healthy axis: one overrun a minute.
      - series: 'fractune_loop_overruns_total{instance="cell:9464", job="fractune", axis="vtol"}'
        values: '0+0.083x60'
      - series: 'fractune_loop_rate_hertz{instance="cell:9464", job="fractune", axis="vtol"}'
        values: '153.846x60'
      # Drive lost at t = 60 s.
      - series: 'fractune_drive_connected{instance="cell:9464", job="fractune", axis="servo"}'
        values: '1x11 0x48'
      - series: 'fractune_axis_safe_state{instance="cell:9464", job="fractune", axis="servo"}'
        values: '0x11 1x48'
      # One validation rollback at t = 100 s.
      - series: 'fractune_validation_rollbacks_total{instance="cell:9464", job="fractune", axis="vtol"}'
        values: '0x19 1x40'
      - series: 'up{instance="cell:9464", job="fractune"}'
        values: '1x60'
    alert_rule_test:
      - eval_time: 1m
        alertname: FractuneLoopOverruns
        exp_alerts: []
      - eval_time: 3m
        alertname: FractuneLoopOverruns
        exp_alerts:
          - exp_labels: {severity: warning, instance: "cell:9464", job: fractune, axis: servo}
            exp_annotations:
              summary: "cell:9464 axis servo: loop ticks overrun their deadline"
              description: "20 overruns/s (more than 1 % of the ticks) for 2 minutes: the machine is overloaded or the loop rate too high."
      - eval_time: 65s
        alertname: FractuneDriveDisconnected
        exp_alerts: []
      - eval_time: 75s
        alertname: FractuneDriveDisconnected
        exp_alerts:
          - exp_labels: {severity: critical, instance: "cell:9464", job: fractune, axis: servo}
            exp_annotations:
              summary: "cell:9464 axis servo: drive link down"
              description: "The daemon has no link to the drive; the axis holds its safe output."
      - eval_time: 75s
        alertname: FractuneAxisInSafeState
        exp_alerts:
          - exp_labels: {severity: critical, instance: "cell:9464", job: fractune, axis: servo}
            exp_annotations:
              summary: "cell:9464 axis servo: in its safe state"
              description: "The axis holds its safe output (a fault, a lost drive, or a drive that never answered); `fractune ctl status servo` says why, `fractune ctl rearm servo` re-arms it."
      - eval_time: 90s
        alertname: FractuneValidationRollback
        exp_alerts: []
      - eval_time: 110s
        alertname: FractuneValidationRollback
        exp_alerts:
          - exp_labels: {severity: warning, instance: "cell:9464", job: fractune, axis: vtol}
            exp_annotations:
              summary: "cell:9464 axis vtol: an applied retune was rolled back"
              description: "The validation window rolled an applied controller back in the last 15 minutes; the stage's report says which limit it crossed."
      - eval_time: 4m
        alertname: FractuneDown
        exp_alerts: []
