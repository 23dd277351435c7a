"""The controller's UDS server (ISO 14229-1) over ISO-TP (ISO 15765-2): ``transport`` carries
the requests on the service's own bus, ``services`` answers each service, ``server`` keeps the
session and dispatches."""
