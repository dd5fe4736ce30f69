# The paper's experiment suite as a Kubernetes Indexed Job: pod i runs shard i/16 into its own
# directory on a shared volume; Kubernetes schedules and retries (a retried pod resumes: runs
# already in its directory are skipped). Build the image with deploy/Dockerfile, then
#   kubectl apply -f deploy/k8s/experiments-job.yaml
# and, when the Job completes, the merge Job below (or run the merge command by hand).
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: pachs-results
spec:
  accessModes: ["ReadWriteMany"]
  resources:
    requests:
      storage: 1Gi
---
apiVersion: batch/v1
kind: Job
metadata:
  name: pachs-paper
spec:
  completionMode: Indexed
  completions: 16
  parallelism: 16
  backoffLimitPerIndex: 3
  # A replacement pod starts only once the failed one is gone: never two writers on one shard
  # directory.
  podReplacementPolicy: Failed
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: pachs
          image: pachs:latest
          command: ["sh", "-c"]
          args:
            - >-
              exec pachs experiments run --suite paper
              --shard "${JOB_COMPLETION_INDEX}/16" --threads 8
              --out "/results/shard-${JOB_COMPLETION_INDEX}" --quiet
          resources:
            requests: {cpu: "8", memory: 8Gi}
            limits: {memory: 8Gi}
          volumeMounts:
            - {name: results, mountPath: /results}
      volumes:
        - name: results
          persistentVolumeClaim: {claimName: pachs-results}
---
# Run after pachs-paper has completed: joins the 16 shard directories and writes the report.
apiVersion: batch/v1
kind: Job
metadata:
  name: pachs-paper-merge
spec:
  suspend: true   # kubectl patch job pachs-paper-merge -p '{"spec":{"suspend":false}}'
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: merge
          image: pachs:latest
          command: ["sh", "-c"]
          args:
            - >-
              pachs experiments merge --out /results/all /results/shard-* &&
              pachs experiments report /results/all
          volumeMounts:
            - {name: results, mountPath: /results}
      volumes:
        - name: results
          persistentVolumeClaim: {claimName: pachs-results}
