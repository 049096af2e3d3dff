# radiomap documentation: .venv/bin/mkdocs build --strict -f docs/mkdocs.yml -d ../out/site
site_name: radiomap
site_description: Exact radio positioning and mapping (radio SLAM / ISAC) workbench on Open3D
docs_dir: pages
strict: true
theme:
  name: readthedocs
nav:
  - Home: index.md
  - User guide:
      - Install: guide/install.md
      - Concepts and frames: guide/concepts.md
      - Architecture: guide/architecture.md
  - Tasks:
      - Script a scene: tasks/scene.md
      - Trace and inspect paths: tasks/trace.md
      - Synthesise and estimate: tasks/estimate.md
      - Map a saved cloud: tasks/map.md
      - SLAM on your own CSV: tasks/slam.md
      - Import paths from another tracer: tasks/import.md
      - Monte Carlo sweeps on Dask: tasks/sweep.md
      - Render figures: tasks/render.md
  - API reference:
      - radiomap: reference/radiomap.md
      - geometry: reference/geometry.md
      - scene: reference/scene.md
      - tracing: reference/tracing.md
      - channel: reference/channel.md
      - estimation and bounds: reference/estimation.md
      - learning: reference/learning.md
      - positioning: reference/positioning.md
      - mapping: reference/mapping.md
      - slam and datasets: reference/slam.md
      - metrics: reference/metrics.md
      - render: reference/render.md
      - sweeps, files, configs, results, scenes: reference/core.md
markdown_extensions:
  - admonition
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: [!relative $config_dir/..]
      check_paths: true
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [..]
          options:
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            heading_level: 2
            members_order: source
            filters: ["!^_"]
