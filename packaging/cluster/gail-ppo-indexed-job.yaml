# `train gail`'s PPO stage as a Kubernetes Indexed Job: one pod per unit, the unit from
# JOB_COMPLETION_INDEX, every unit writing into one ReadWriteMany volume. The stages after it
# are applied in turn, each once the one before is Complete:
#
#   kubectl apply -f gail-ppo-indexed-job.yaml
#   kubectl wait --for=condition=complete --timeout=24h job/gail-ppo
#   kubectl apply -f gail-train-job.yaml
#   kubectl wait --for=condition=complete --timeout=24h job/gail-train
#   kubectl apply -f gail-evaluation-indexed-job.yaml
#   kubectl wait --for=condition=complete --timeout=24h job/gail-evaluation
#   kubectl apply -f gail-merge-job.yaml
#
# completions must equal --units; every stage must be given the same protocol arguments
# (here --seed 0, the full pipeline). Image and claim as in fig6-indexed-job.yaml.
apiVersion: batch/v1
kind: Job
metadata:
  name: gail-ppo
spec:
  completionMode: Indexed
  completions: 24
  parallelism: 8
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
            - exec train gail --stage ppo --dir /shared/gail --unit "$JOB_COMPLETION_INDEX"
              --units 24 --threads 1 --seed 0
          resources:
            requests: { cpu: "1", memory: 1Gi }
          volumeMounts:
            - { name: shared, mountPath: /shared }
      volumes:
        - name: shared
          persistentVolumeClaim: { claimName: gail-shared }
