"""Alembic migrations of the results database (``callosum.framework.store.db.connect`` applies them).

Revision 0001 is the schema as of commit a58df47, before migrations existed; every later
change to the tables in ``framework/store/db.py`` needs a revision here (a test compares the
migrated schema with the ORM's). Revisions create only what is missing, so a database
written before it was versioned upgrades from 0001 like any other.
"""
