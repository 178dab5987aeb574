# The namespace of the Ray clusters and jobs, and the shared volume every Ray pod mounts at /data:
#
#   /data/raw/<dataset>/     input footage (sessions, Cityscapes, KITTI layouts; infra/README.md)
#   /data/shards/<dataset>/  ingest output: train/ and val/ shards, manifest.parquet, summary.json
#   /data/runs/<run name>/   Ray Train checkpoints (--storage); a resubmitted job resumes here
#
# A ReadWriteMany file system (EFS, Filestore, Azure Files, CephFS, NFS...): Ray Train writes
# checkpoints to a path that all nodes share (docs/ecosystem.md #7), and every rank reads its
# own shards (which could also live in s3://, see infra/README.md).
apiVersion: v1
kind: Namespace
metadata:
  name: twostream
---
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: twostream-data
  namespace: twostream
spec:
  accessModes: ["ReadWriteMany"]
  storageClassName: efs-sc # fill in: a ReadWriteMany storage class of your cluster
  resources:
    requests:
      # D1M at 320x320: about 26 KiB per stored JPEG (BENCHMARKS.md, dedup speed: 320x320,
      # quality 92), 3 per sample, so about 80 GB of shards per million samples; the raw footage
      # is usually far larger. Size for raw + shards + checkpoints.
      storage: 2Ti
