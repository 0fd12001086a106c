# Prometheus scrape configuration for a lab of robots running maggied with
#     [maggied.metrics]
#     address = "127.0.0.1:9321"
# Each robot's metrics are on its loopback: scrape them through the shipped nginx site
# (systemd/maggie-dashboard.nginx proxies /metrics when maggied serves them on a Unix
# socket, address = "unix:/run/maggie/metrics.sock"), with the dashboard's viewer token
# (`maggie console dashboard-url viewer` prints it) in a file Prometheus reads.
#
#     promtool check config maggie-scrape.yml
global:
  scrape_interval: 15s
  evaluation_interval: 15s

rule_files:
  - maggie-alerts.yml

scrape_configs:
  - job_name: maggie
    metrics_path: /metrics
    authorization:
      type: Bearer
      credentials_file: /etc/prometheus/maggie-viewer.token
    static_configs:
      - targets: ["maggie-1.lab:8321", "maggie-2.lab:8321"]
        labels:
          lab: hri
