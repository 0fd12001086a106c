# Alert rules for robots running maggied (see maggie-scrape.yml).
#
#     promtool check rules maggie-alerts.yml
groups:
  - name: maggie
    rules:
      - alert: MaggieOutOfTheSecureArea
        # Wb below the secure line for ten minutes: the robot is not keeping its needs met
        expr: max_over_time(maggie_secure[10m]) == 0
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
        expr: max by (instance, reason) (maggie_hold{reason!~"paused|pausing|estop"}) == 1
        for: 5m
        labels:
          severity: warning
        annotations:
          summary: "{{ $labels.instance }}: held ({{ $labels.reason }}) for 5 min"
      - alert: MaggieDiskNearlyFull
        # the state directory past 90 % of its retention bound (500 MB by default), or the
        # filesystem it is on nearly full (node_exporter's figures, where a lab runs it)
        expr: maggie_state_bytes > 0.9 * 500e6 or (node_filesystem_avail_bytes{mountpoint="/var/lib"} / node_filesystem_size_bytes{mountpoint="/var/lib"}) < 0.05
        for: 10m
        labels:
          severity: warning
        annotations:
          summary: "{{ $labels.instance }}: the robot's disk is nearly full"
      - alert: MaggieRestarted
        expr: changes(maggie_robot_start_time_seconds{job="maggie"}[1h]) > 3
        labels:
          severity: warning
        annotations:
          summary: "{{ $labels.instance }}: maggied started more than 3 times in an hour"
