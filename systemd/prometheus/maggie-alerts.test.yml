# Unit tests of maggie-alerts.yml: each rule fires when it should and not when it should not.
#
#     promtool test rules maggie-alerts.test.yml
# (tests/test_metrics.py runs it where Debian's prometheus package is installed)
rule_files:
  - maggie-alerts.yml
evaluation_interval: 1m

tests:
  # -- MaggieDown, MaggieNotScraped ---------------------------------------------------------
  - interval: 1m
    input_series:
      - series: 'up{job="maggie", instance="r1"}'
        values: '1 1 0x6'
      - series: 'up{job="maggie", instance="r2"}'
        values: '1x7'
    alert_rule_test:
      - eval_time: 3m          # down for 1 min: not yet
        alertname: MaggieDown
        exp_alerts: []
      - eval_time: 5m          # down since 2m, for 2m: fires, for r1 alone
        alertname: MaggieDown
        exp_alerts:
          - exp_labels: {severity: critical, job: maggie, instance: r1}
            exp_annotations:
              summary: "r1: maggied does not answer its scrapes for 2 min"
      - eval_time: 7m          # targets there (one down): not "not scraped"
        alertname: MaggieNotScraped
        exp_alerts: []
  - interval: 1m
    input_series:
      - series: 'node_load1{instance="pc"}'
        values: '1x10'
    alert_rule_test:
      - eval_time: 4m
        alertname: MaggieNotScraped
        exp_alerts: []
      - eval_time: 6m
        alertname: MaggieNotScraped
        exp_alerts:
          - exp_labels: {severity: critical, job: maggie}
            exp_annotations:
              summary: "no maggied is scraped (job maggie) for 5 min"

  # -- MaggieOutOfTheSecureArea --------------------------------------------------------------
  - interval: 1m
    input_series:
      # r1: out of the secure area from its first sample on, free to act
      - series: 'maggie_secure{job="maggie", instance="r1"}'
        values: '0x15'
      - series: 'maggie_wellbeing{job="maggie", instance="r1"}'
        values: '10x15'
      - series: 'maggie_estop{job="maggie", instance="r1"}'
        values: '0x15'
      # r2: out too, but e-stopped by an operator all along
      - series: 'maggie_secure{job="maggie", instance="r2"}'
        values: '0x15'
      - series: 'maggie_estop{job="maggie", instance="r2"}'
        values: '1x15'
      # r3: out too, but paused
      - series: 'maggie_secure{job="maggie", instance="r3"}'
        values: '0x15'
      - series: 'maggie_estop{job="maggie", instance="r3"}'
        values: '0x15'
      - series: 'maggie_hold{job="maggie", instance="r3", reason="paused"}'
        values: '1x15'
      - series: 'maggie_hold{job="maggie", instance="r3", reason="pausing"}'
        values: '0x15'
      # r4: in and out, never 10 min out
      - series: 'maggie_secure{job="maggie", instance="r4"}'
        values: '0 0 0 0 0 1 0 0 0 0 0 1 0 0 0 0'
      - series: 'maggie_estop{job="maggie", instance="r4"}'
        values: '0x15'
    alert_rule_test:
      - eval_time: 1m          # a target's first samples: not 10 min of anything
        alertname: MaggieOutOfTheSecureArea
        exp_alerts: []
      - eval_time: 9m
        alertname: MaggieOutOfTheSecureArea
        exp_alerts: []
      - eval_time: 11m         # r1 alone: r2 held by its e-stop, r3 paused, r4 came back
        alertname: MaggieOutOfTheSecureArea
        exp_alerts:
          - exp_labels: {severity: warning, job: maggie, instance: r1}
            exp_annotations:
              summary: "r1: out of the secure area for 10 min"
              description: "Wb 10.0 is below the secure line."

  # -- MaggieBoardNotReady, MaggieHeld -------------------------------------------------------
  - interval: 1m
    input_series:
      - series: 'maggie_board_ready{job="maggie", instance="r1", board="BASE"}'
        values: '1 0x5'
      - series: 'maggie_board_ready{job="maggie", instance="r1", board="IR"}'
        values: '1x6'
      - series: 'maggie_hold{job="maggie", instance="r1", reason="disk full"}'
        values: '0 1x8'
      - series: 'maggie_hold{job="maggie", instance="r1", reason="paused"}'
        values: '1x9'
    alert_rule_test:
      - eval_time: 2m
        alertname: MaggieBoardNotReady
        exp_alerts: []
      - eval_time: 3m
        alertname: MaggieBoardNotReady
        exp_alerts:
          - exp_labels: {severity: critical, job: maggie, instance: r1, board: BASE}
            exp_annotations:
              summary: "r1: board BASE not ready for 2 min"
      - eval_time: 5m
        alertname: MaggieHeld
        exp_alerts: []
      - eval_time: 6m          # disk full for 5 min; the pause is the operator's, never an alert
        alertname: MaggieHeld
        exp_alerts:
          - exp_labels: {severity: warning, job: maggie, instance: r1, reason: "disk full"}
            exp_annotations:
              summary: "r1: held (disk full) for 5 min"

  # -- MaggieStateOverItsBound, MaggieDiskNearlyFull ---------------------------------------
  - interval: 1m
    input_series:
      # r1: at 95 % of its bound, as retention keeps a robot that lived long: no alert
      - series: 'maggie_state_bytes{job="maggie", instance="r1"}'
        values: '475e6x12'
      - series: 'maggie_state_max_bytes{job="maggie", instance="r1"}'
        values: '500e6x12'
      - series: 'maggie_state_fs_avail_bytes{job="maggie", instance="r1"}'
        values: '40e9x12'
      - series: 'maggie_state_fs_size_bytes{job="maggie", instance="r1"}'
        values: '100e9x12'
      # r2: over its bound (what it cannot do without outgrew it), on a filesystem 2 % free
      - series: 'maggie_state_bytes{job="maggie", instance="r2"}'
        values: '510e6x12'
      - series: 'maggie_state_max_bytes{job="maggie", instance="r2"}'
        values: '500e6x12'
      - series: 'maggie_state_fs_avail_bytes{job="maggie", instance="r2"}'
        values: '2e9x12'
      - series: 'maggie_state_fs_size_bytes{job="maggie", instance="r2"}'
        values: '100e9x12'
      # r3: well within its bound, but too little room left for it to grow to the bound
      - series: 'maggie_state_bytes{job="maggie", instance="r3"}'
        values: '100e6x12'
      - series: 'maggie_state_max_bytes{job="maggie", instance="r3"}'
        values: '500e6x12'
      - series: 'maggie_state_fs_avail_bytes{job="maggie", instance="r3"}'
        values: '300e6x12'
      - series: 'maggie_state_fs_size_bytes{job="maggie", instance="r3"}'
        values: '4e9x12'
    alert_rule_test:
      - eval_time: 9m
        alertname: MaggieStateOverItsBound
        exp_alerts: []
      - eval_time: 11m
        alertname: MaggieStateOverItsBound
        exp_alerts:
          - exp_labels: {severity: warning, job: maggie, instance: r2}
            exp_annotations:
              summary: "r2: the state is over its retention bound (max_mb) for 10 min"
      - eval_time: 9m
        alertname: MaggieDiskNearlyFull
        exp_alerts: []
      - eval_time: 11m
        alertname: MaggieDiskNearlyFull
        exp_alerts:
          - exp_labels: {severity: warning, job: maggie, instance: r2}
            exp_annotations:
              summary: "r2: the state's filesystem is nearly full"
          - exp_labels: {severity: warning, job: maggie, instance: r3}
            exp_annotations:
              summary: "r3: the state's filesystem is nearly full"

  # -- MaggieRestarted -----------------------------------------------------------------------
  - interval: 5m
    input_series:
      # r1: four starts within the hour (the series begins at the first)
      - series: 'maggie_robot_start_time_seconds{job="maggie", instance="r1"}'
        values: '1000 1000 1600 1600 2200 2200 2800 2800 2800 2800 2800 2800 2800'
      # r2: three starts within the hour
      - series: 'maggie_robot_start_time_seconds{job="maggie", instance="r2"}'
        values: '1000 1000 1600 1600 2200 2200 2200 2200 2200 2200 2200 2200 2200'
    alert_rule_test:
      - eval_time: 20m         # three starts each so far
        alertname: MaggieRestarted
        exp_alerts: []
      - eval_time: 30m         # r1's fourth; r2 still three
        alertname: MaggieRestarted
        exp_alerts:
          - exp_labels: {severity: warning, job: maggie, instance: r1}
            exp_annotations:
              summary: "r1: maggied started 4 times or more in an hour"
