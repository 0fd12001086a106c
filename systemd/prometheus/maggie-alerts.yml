# Alert rules for robots running maggied (see maggie-scrape.yml).
#
#     promtool check rules maggie-alerts.yml
#     promtool test rules maggie-alerts.test.yml     (each rule: fires when it should, not when not)
groups:
  - name: maggie
    rules:
      - alert: MaggieDown
        # the robot's service does not answer its scrapes (stopped, crashed, its PC off)
        expr: up{job="maggie"} == 0
        for: 2m
        labels:
          severity: critical
        annotations:
          summary: "{{ $labels.instance }}: maggied does not answer its scrapes for 2 min"
      - alert: MaggieNotScraped
        # no robot is scraped at all (the scrape configuration lost, every target gone)
        expr: absent(up{job="maggie"})
        for: 5m
        labels:
          severity: critical
        annotations:
          summary: "no maggied is scraped (job maggie) for 5 min"
      - alert: MaggieOutOfTheSecureArea
        # Wb below the secure line for ten minutes while the robot is free to act on it: not
        # while an operator holds it (an e-stop, a pause), which is no failure of its own
        expr: >
          maggie_secure == 0
          unless on (instance, job) (maggie_estop == 1)
          unless on (instance, job) (max by (instance, job) (maggie_hold{reason=~"paused|pausing"}) == 1)
        for: 10m
        labels:
          severity: warning
        annotations:
          summary: "{{ $labels.instance }}: out of the secure area for 10 min"
          description: "Wb {{ with printf \"maggie_wellbeing{instance='%s'}\" $labels.instance | query }}{{ . | first | value | printf \"%.1f\" }}{{ end }} is below the secure line."
      - alert: MaggieBoardNotReady
        expr: maggie_board_ready == 0
        for: 2m
        labels:
          severity: critical
        annotations:
          summary: "{{ $labels.instance }}: board {{ $labels.board }} not ready for 2 min"
      - alert: MaggieHeld
        # a hold the service keeps by itself (disk full, bus down, boards, no plan)
        expr: max by (instance, job, reason) (maggie_hold{reason!~"paused|pausing|estop"}) == 1
        for: 5m
        labels:
          severity: warning
        annotations:
          summary: "{{ $labels.instance }}: held ({{ $labels.reason }}) for 5 min"
      - alert: MaggieStateOverItsBound
        # retention keeps the state within max_mb (maggie_state_max_bytes) by design, so a state
        # at its bound is a robot living normally; over it, what it cannot do without (the live
        # segment, its base and snapshot, the live decision log) outgrew the bound: raise max_mb
        expr: maggie_state_bytes > maggie_state_max_bytes
        for: 10m
        labels:
          severity: warning
        annotations:
          summary: "{{ $labels.instance }}: the state is over its retention bound (max_mb) for 10 min"
      - alert: MaggieDiskNearlyFull
        # the filesystem the state directory is on (whatever its mount point), as maggied
        # measures it: under 5 % free, or too little for the state to grow to its bound
        expr: >
          maggie_state_fs_avail_bytes / maggie_state_fs_size_bytes < 0.05
          or maggie_state_fs_avail_bytes < (maggie_state_max_bytes - maggie_state_bytes)
        for: 10m
        labels:
          severity: warning
        annotations:
          summary: "{{ $labels.instance }}: the state's filesystem is nearly full"
      - alert: MaggieRestarted
        # four starts in an hour are three changes of the start time within it (a first start
        # inside the hour is no change: it is the series' first sample)
        expr: changes(maggie_robot_start_time_seconds{job="maggie"}[1h]) >= 3
        labels:
          severity: warning
        annotations:
          summary: "{{ $labels.instance }}: maggied started 4 times or more in an hour"
