"""The world and the sensor (paper §II, §IV): vehicle motion, base station and surfaces,
visibility, the channel function h and its inverses, the likelihood table, scenarios, the
measurement simulator and the file formats (docs/model.md, docs/likelihood.md, docs/files.md).
No estimation."""
