# The Fig. 6 protocol as a Kubernetes Indexed Job: one pod per unit, the unit from
# JOB_COMPLETION_INDEX (set by Kubernetes in Indexed mode), every unit writing into one
# ReadWriteMany volume. The merge is fig6-merge-job.yaml, applied once this job is Complete:
#
#   kubectl apply -f fig6-indexed-job.yaml
#   kubectl wait --for=condition=complete --timeout=24h job/fig6-units
#   kubectl apply -f fig6-merge-job.yaml
#
# completions must equal the --units argument below; parallelism is how many run at once.
# The image is one holding the train binary (packaging/build-deb.sh's package installed in a
# Debian image, for instance); the claim `fig6-shared` a ReadWriteMany volume of your cluster.
apiVersion: batch/v1
kind: Job
metadata:
  name: fig6-units
spec:
  completionMode: Indexed
  completions: 12
  parallelism: 4
  # A unit that fails is retried; beyond that the job fails and the merge is not applied.
  backoffLimitPerIndex: 2
  maxFailedIndexes: 0
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: unit
          image: lapsim-train:latest
          command: ["/bin/sh", "-c"]
          args:
            - exec train fig6 --out /shared/fig6 --unit "$JOB_COMPLETION_INDEX" --units 12
              --threads 2 --episodes 1500 --seeds 10
          resources:
            requests: { cpu: "2", memory: 2Gi }
          volumeMounts:
            - { name: shared, mountPath: /shared }
      volumes:
        - name: shared
          persistentVolumeClaim: { claimName: fig6-shared }
