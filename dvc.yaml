stages:
  fetch_tle:
    cmd: python pipeline/fetch_tle.py
    deps:
      - pipeline/fetch_tle.py
      - src/satavoid/astro/tle.py
      - src/satavoid/astro/celestrak.py
    params:
      - tle
    outs:
      - data/raw/tle
