# The merge of fig6-indexed-job.yaml's units (apply once that job is Complete): the outputs
# of the one-machine `train fig6`, byte for byte, into /shared/fig6/out. A missing or foreign
# unit fails the pod with the reason in its log, and nothing partial is written.
apiVersion: batch/v1
kind: Job
metadata:
  name: fig6-merge
spec:
  backoffLimit: 0
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: merge
          image: lapsim-train:latest
          command: ["train", "merge", "/shared/fig6", "--out", "/shared/fig6/out"]
          volumeMounts:
            - { name: shared, mountPath: /shared }
      volumes:
        - name: shared
          persistentVolumeClaim: { claimName: fig6-shared }
