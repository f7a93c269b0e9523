openapi: 3.1.0
info:
  title: LightSplat
  version: 0.1.0
  description: >
    The query server is not implemented yet; this build ships only the command line
    (distill, select, segment, render, demo). Paths are added with the server.
paths: {}
