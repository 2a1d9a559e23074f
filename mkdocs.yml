# Documentation site: pip install -e '.[docs]' && mkdocs serve   (CI: mkdocs build --strict)
site_name: hmhs
site_description: Safety control of hidden mode hybrid systems (Verma & Del Vecchio)
repo_url: ""
docs_dir: docs
strict: true
use_directory_urls: false
theme:
  name: mkdocs
  highlightjs: false   # no CDN: the site reads offline (checked in headless Chromium)
validation:
  nav:
    omitted_files: info
    not_found: warn
  links:
    not_found: warn
    anchors: warn
    unrecognized_links: warn
markdown_extensions:
  - toc:
      permalink: true
  - tables
  - admonition
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true
  - pymdownx.superfences
plugins:
  - search
  - autorefs
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            show_signature_annotations: true
            separate_signature: true
            members_order: source
            filters: ["!^_"]
            merge_init_into_class: true
            heading_level: 2
nav:
  - Home: index.md
  - Guides:
      - From the paper to the code: method.md
      - Architecture: architecture.md
      - Scenes (N agents): scene.md
      - Measurement errors and delays: noise.md
      - SUMO integration: sumo.md
      - Scenario files: scenarios.md
      - Validation campaigns: campaigns.md
      - Grid capture sets (tutorial): grid.md
      - Your own model in 30 lines: tutorial-own-model.md
      - Gymnasium safety shield: gymnasium.md
      - Side by side with RSS: rss.md
      - Real maps and recorded drivers (CommonRoad): commonroad.md
  - API reference:
      - Overview: api/index.md
      - Models, estimators, sets: api/core.md
      - Kinematics, Pre and capture sets: api/capture.md
      - Scenes, supervisors and simulation: api/supervisor.md
      - Campaigns: api/campaign.md
      - Scenario files and examples: api/examples.md
      - Application layer (commands): api/app.md
      - Integrations (SUMO, RSS): api/integrations.md
