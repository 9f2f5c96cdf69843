# Prometheus scrape config for fractune cell controllers (one daemon each,
# `[daemon] metrics_listen = "0.0.0.0:9464"` or `fractune run --metrics ADDR`).
# Check it with `promtool check config configs/prometheus/prometheus.yml`.
global:
  scrape_interval: 1s        # the loops' timing changes fast; 1 s costs little
  evaluation_interval: 5s

rule_files:
  - rules.yml

scrape_configs:
  - job_name: fractune
    metrics_path: /metrics
    static_configs:
      - targets:
          - 127.0.0.1:9464           # this machine
        # - cell-07.plant.example:9464
        labels:
          site: line-1
