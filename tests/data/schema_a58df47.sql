-- The results database schema as callosum wrote it at commit a58df47 (SQLite, no migrations yet).
CREATE TABLE studies (
	id INTEGER NOT NULL, 
	name VARCHAR(200) NOT NULL, 
	description TEXT NOT NULL, 
	path TEXT NOT NULL, 
	reference TEXT NOT NULL, 
	created_at DATETIME NOT NULL, 
	PRIMARY KEY (id), 
	UNIQUE (name)
);
CREATE TABLE study_runs (
	study_id INTEGER NOT NULL, 
	"key" VARCHAR(64) NOT NULL, 
	position INTEGER NOT NULL, 
	PRIMARY KEY (study_id, "key"), 
	FOREIGN KEY(study_id) REFERENCES studies (id)
);
CREATE TABLE runs (
	id INTEGER NOT NULL, 
	study_id INTEGER NOT NULL, 
	"key" VARCHAR(64) NOT NULL, 
	label VARCHAR(200), 
	status VARCHAR(16) NOT NULL, 
	seed INTEGER NOT NULL, 
	config TEXT NOT NULL, 
	started_at DATETIME, 
	finished_at DATETIME, 
	duration_s FLOAT, 
	error TEXT, 
	PRIMARY KEY (id), 
	UNIQUE (study_id, "key"), 
	CONSTRAINT run_status CHECK (status IN ('running', 'finished', 'failed')), 
	FOREIGN KEY(study_id) REFERENCES studies (id)
);
CREATE INDEX ix_runs_study_id ON runs (study_id);
CREATE TABLE params (
	run_id INTEGER NOT NULL, 
	"key" VARCHAR(200) NOT NULL, 
	value TEXT NOT NULL, 
	PRIMARY KEY (run_id, "key"), 
	FOREIGN KEY(run_id) REFERENCES runs (id)
);
CREATE TABLE metrics (
	id INTEGER NOT NULL, 
	run_id INTEGER NOT NULL, 
	name VARCHAR(200) NOT NULL, 
	step INTEGER NOT NULL, 
	value FLOAT, 
	PRIMARY KEY (id), 
	FOREIGN KEY(run_id) REFERENCES runs (id)
);
CREATE INDEX ix_metrics_run_id ON metrics (run_id);
CREATE TABLE artifacts (
	id INTEGER NOT NULL, 
	run_id INTEGER NOT NULL, 
	name VARCHAR(200) NOT NULL, 
	path TEXT NOT NULL, 
	sha256 VARCHAR(64) NOT NULL, 
	bytes INTEGER NOT NULL, 
	PRIMARY KEY (id), 
	FOREIGN KEY(run_id) REFERENCES runs (id)
);
CREATE INDEX ix_artifacts_run_id ON artifacts (run_id);
