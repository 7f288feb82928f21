"""Assembly: the station, the object catalog, the full diagram and the command line."""
