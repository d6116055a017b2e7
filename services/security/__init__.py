"""Security of the bus and the models: roles and access control (``roles``), each process's credentials and TLS
files (``auth``), signed model bundles (``signing``) and the directory of secrets a run or deployment uses
(``local``)."""
